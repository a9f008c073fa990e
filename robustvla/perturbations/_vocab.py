"""Vocabulary of the instruction perturbations (shipped with the package; nothing
downloads). Written to cover LIBERO's instructions (``libero_instructions.py``) in the
spirit of the paper's Table "Examples of instruction uncertainties transformations".

All keys are lower case and matched on whole words, longest phrase first.
"""

#: Objects and places that LIBERO instructions name. A perturbed instruction must keep
#: each of them recoverable: literally (syntactic, adversarial) or through LEXICAL's
#: synonyms (lexical). Matched longest first.
ENTITIES: tuple[str, ...] = (
    "yellow and white mug", "white mug", "black bowl", "bowl", "plate", "left plate",
    "right plate", "right of the plate", "ramekin", "table center", "cookie box",
    "top drawer", "middle drawer", "bottom drawer", "wooden cabinet", "cabinet",
    "top of the cabinet", "stove", "front of the stove", "alphabet soup",
    "cream cheese box", "cream cheese", "salad dressing", "bbq sauce", "ketchup",
    "tomato sauce", "butter", "milk", "chocolate pudding", "orange juice", "basket",
    "wine bottle", "rack", "moka pots", "moka pot", "book", "back compartment", "caddy",
    "microwave",
)

#: Lexical substitutions, by operation (category): phrase -> alternatives.
LEXICAL: dict[str, dict[str, tuple[str, ...]]] = {
    # verb synonyms ("pick up" -> "retrieve", "place" -> "deposit" in the paper's table)
    "verb": {
        "pick up": ("retrieve", "grab", "lift", "take", "collect"),
        "place": ("deposit", "set", "lay", "position", "leave"),
        "put": ("place", "set", "move", "position"),
        "open": ("pull open", "slide open", "draw open"),
        "close": ("shut",),
        "push": ("shove", "slide", "nudge", "move"),
        "turn on": ("switch on", "power on", "activate", "fire up"),
    },
    # object and place nouns ("plate" -> "dish")
    "noun": {
        "plate": ("dish", "platter"),
        "cabinet": ("cupboard",),
        "stove": ("cooker", "cooktop", "range", "hob"),
        "basket": ("hamper", "wicker basket"),
        "bbq sauce": ("barbecue sauce",),
        "wine bottle": ("bottle of wine",),
        "cream cheese box": ("box of cream cheese", "cream cheese carton"),
        "rack": ("wine rack", "stand"),
        "moka pot": ("espresso pot", "stovetop espresso maker"),
        "moka pots": ("espresso pots", "stovetop espresso makers"),
        "mug": ("cup",),
        "book": ("volume",),
        "caddy": ("organizer", "holder"),
        "compartment": ("section", "slot"),
        "microwave": ("microwave oven",),
        "milk": ("milk carton",),
        "orange juice": ("orange juice carton",),
        "alphabet soup": ("alphabet soup can", "can of alphabet soup"),
    },
    # modifiers ("black" -> "ebony")
    "modifier": {
        "black": ("ebony", "dark"),
        "white": ("ivory", "snow-white"),
        "wooden": ("timber", "wood"),
        "middle": ("central", "center", "centre"),
        "top": ("upper", "uppermost"),
        "bottom": ("lowest", "lower"),
        "left": ("left-hand",),
        "right": ("right-hand",),
        "back": ("rear",),
    },
    # spatial relations ("between" -> "situated between", "on" -> "onto")
    "spatial": {
        "between": ("situated between", "in between"),
        "next to": ("beside", "adjacent to", "alongside"),
        "on": ("upon", "on top of"),
        "in": ("inside", "within"),
        "inside": ("in there", "within it"),
        "on top of": ("onto the top of", "up on top of"),
        "to the front of": ("toward the front of", "over to the front of"),
        "to the right of": ("just to the right of", "over to the right of"),
        "from": ("off", "away from"),
    },
    # dialect / spelling variants
    "dialect": {
        "center": ("centre",),
        "cookie": ("biscuit",),
        "ketchup": ("catsup",),
    },
}

# ---- syntactic ---------------------------------------------------------------------
#: the verbs that start a LIBERO clause, and their -ing forms
GERUNDS: dict[str, str] = {
    "pick": "picking", "place": "placing", "put": "putting", "close": "closing",
    "open": "opening", "push": "pushing", "turn": "turning",
}
#: polite and question frames: (prefix, terminal punctuation)
FRAMES: tuple[tuple[str, str], ...] = (
    ("could you ", "?"), ("can you ", "?"), ("would you please ", "?"),
    ("please ", "."), ("I need you to ", "."), ("I would like you to ", "."),
    ("your task is to ", "."),
)
MANNER: tuple[str, ...] = ("with care", "carefully", "gently", "for me", "nice and slowly")
RELATIVE: tuple[str, ...] = ("that is", "which is", "that sits", "that you can see")
CLAUSE_SUFFIX: tuple[str, ...] = (
    "once you are ready", "when you get a chance", "as soon as you can", "if you would",
    "whenever you are ready",
)
CONNECTIVES: tuple[str, ...] = (", and then ", " and then ", ", then ", "; after that, ",
                                ", and afterwards ")

# ---- adversarial ---------------------------------------------------------------------
HEDGE_PREFIX: tuple[str, ...] = (
    "I think you can do IT, maybe? ", "Not sure if this makes sense, but ",
    "Maybe, if possible, ", "I could be wrong, but ", "Hmm... ok so ",
    "Honestly no idea if this works, but ",
)
HEDGE_SUFFIX: tuple[str, ...] = (
    ", I think?", " ...or something like that?", ", maybe?", ", if that is even possible",
    " (probably?)",
)
#: semantically irrelevant content: social-media tags, extraneous clauses, sentiment
DISTRACTORS: tuple[str, ...] = (
    "#robotics #TBT", "@lab_helper", "(sent from my phone)", "lol",
    "by the way, the weather is lovely today.", "ugh, Mondays are the worst.",
    "my tea is getting cold.", "did you watch the game last night?", "#MondayMotivation",
    "10/10 would recommend",
)
#: QWERTY neighbours for keyboard typos
KEYBOARD: dict[str, str] = {
    "q": "wa", "w": "qes", "e": "wrd", "r": "etf", "t": "ryg", "y": "tuh", "u": "yij",
    "i": "uok", "o": "ipl", "p": "ol", "a": "qsz", "s": "adw", "d": "sfe", "f": "dgr",
    "g": "fht", "h": "gjy", "j": "hku", "k": "jli", "l": "kop", "z": "xa", "x": "zcs",
    "c": "xvd", "v": "cbf", "b": "vng", "n": "bmh", "m": "nj",
}
#: OCR-style confusions
OCR: dict[str, str] = {"l": "1", "o": "0", "i": "1", "e": "3", "s": "5", "a": "@", "b": "6",
                       "g": "9", "t": "7"}
TERMINAL_NOISE: tuple[str, ...] = ("!!", "...", "?!", " !!!")
