"""Instruction uncertainties (paper appendix A.4 and its Table "Examples of instruction
uncertainties transformations").

``p(text)`` returns the perturbed instruction, a deterministic function of the seed given
to ``reset`` and of ``text`` (the instruction is given once, at t = 0). Each kind has a
small set of operations; it picks some with its generator and applies them in a fixed
order. The transformations keep the meaning: every object and place the instruction
names (``_vocab.ENTITIES``) stays in the text, literally (syntactic, adversarial) or as a
synonym from ``_vocab.LEXICAL`` (lexical). ``sample_params(text)`` also reports the
operations applied.

Ready-made variants (e.g. written by an LLM offline) can be used instead:
``make("instruction/lexical", variants_file="variants.json")`` with a JSON object mapping
an instruction to a list of variants (optionally nested under the kind's short name,
``{"lexical": {...}}``); one is chosen by seed. Instructions not in the file fall back to
the built-in generator.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from . import _vocab as V
from .base import Perturbation, _require, register

_WORD = re.compile(r"^(\W*)(.*?)(\W*)$")


def _split(text: str) -> tuple[list[str], list[str]]:
    """Whitespace tokens and their lower-case cores (surrounding punctuation stripped)."""
    tokens = text.split()
    cores = [_WORD.match(t).group(2).lower() for t in tokens]
    return tokens, cores


def _match_phrases(cores: list[str], phrases: dict[str, Any] | set[str]
                   ) -> list[tuple[int, int, str]]:
    """Left-to-right, longest-first whole-word matches: (start, end, phrase)."""
    longest = max((len(p.split()) for p in phrases), default=1)
    out, i = [], 0
    while i < len(cores):
        for n in range(min(longest, len(cores) - i), 0, -1):
            phrase = " ".join(cores[i:i + n])
            if phrase in phrases:
                out.append((i, i + n, phrase))
                i += n
                break
        else:
            i += 1
    return out


def find_entities(text: str) -> list[str]:
    """The objects and places (from ``ENTITIES``) that ``text`` names, in order."""
    return [p for _, _, p in _match_phrases(_split(text)[1], set(V.ENTITIES))]


def _entity_token_spans(text: str) -> list[tuple[int, int]]:
    return [(s, e) for s, e, _ in _match_phrases(_split(text)[1], set(V.ENTITIES))]


@lru_cache(maxsize=1)
def _lexicon() -> dict[str, tuple[str, tuple[str, ...]]]:
    """phrase -> (category, alternatives)."""
    out: dict[str, tuple[str, tuple[str, ...]]] = {}
    for cat, table in V.LEXICAL.items():
        for phrase, alts in table.items():
            if phrase in out:
                raise ValueError(f"lexical phrase {phrase!r} listed twice")
            out[phrase] = (cat, tuple(alts))
    return out


def synonyms(phrase: str) -> tuple[str, ...]:
    """The lexical alternatives of ``phrase`` (empty when it has none)."""
    entry = _lexicon().get(phrase.lower())
    return entry[1] if entry else ()


@lru_cache(maxsize=16)
def _load_variants(path: str, kind: str) -> dict[str, list[str]]:
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object mapping instructions to variants")
    if isinstance(data.get(kind), dict):
        data = data[kind]
    out = {}
    for k, v in data.items():
        if not (isinstance(v, list) and v and all(isinstance(s, str) for s in v)):
            raise ValueError(f"{path}: variants of {k!r} must be a non-empty list of strings")
        out[k.strip().lower()] = v
    return out


def _capitalize(s: str) -> str:
    return s[:1].upper() + s[1:]


@dataclasses.dataclass(eq=False)
class InstructionPerturbation(Perturbation):
    """Base of the instruction perturbations: ``p(text) -> str``."""

    variants_file: str | None = None  # JSON {instruction: [variants]}; chosen by seed
    per: ClassVar[str] = "episode"
    OPS: ClassVar[tuple[str, ...]] = ()

    def __call__(self, text: str, step: int = 0) -> str:
        return self.sample_params(text)["text"]

    def resolved(self) -> dict[str, Any]:
        """As for every perturbation, plus the content hash of ``variants_file``: editing
        the file changes the output."""
        out = super().resolved()
        if self.variants_file is not None:
            path = Path(self.variants_file)
            _require(path.is_file(), f"{self.name}: variants_file {path} does not exist")
            out["variants_sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
        return out

    def sample_params(self, text: str) -> dict[str, Any]:
        """The perturbed text and the operations applied (``ops``)."""
        if self.variants_file is not None:
            variants = _load_variants(str(self.variants_file), self.name.split("/")[1])
            options = variants.get(text.strip().lower())
            if options:
                i = int(self.rng("variant", text).integers(len(options)))
                return {"text": options[i], "ops": ["variants_file"], "variant": i}
        return self._transform(text)

    def _transform(self, text: str) -> dict[str, Any]:
        raise NotImplementedError

    def _greedy(self, text: str, n_ops: int, funcs: dict[str, Any]) -> dict[str, Any]:
        """Pick up to ``n_ops`` operations in a seeded random order, keeping an operation
        only if, applied with the others in the canonical order ``OPS``, each one changes
        the text; return the text with the kept set applied."""
        order = self.rng("order", text).permutation(len(self.OPS))

        def run(chosen):
            t = text
            for name in self.OPS:
                if name in chosen:
                    new = funcs[name](t, self.rng("op", name, text))
                    if new == t:
                        return None
                    t = new
            return t

        chosen: list[str] = []
        for j in order:
            if len(chosen) >= n_ops:
                break
            trial = chosen + [self.OPS[j]]
            if run(trial) is not None:
                chosen = trial
        out = run(chosen) if chosen else text
        return {"text": out, "ops": [o for o in self.OPS if o in chosen]}


# ---------------------------------------------------------------------------------------
@register("instruction/lexical")
class LexicalTransform(InstructionPerturbation):
    """Lexical transform: word-level substitutions that keep the meaning and the syntax
    (paper: "Retrieve the ebony bowl situated between the dish and the ramekin and deposit
    it onto the dish").

    Operations (categories of ``_vocab.LEXICAL``): ``verb`` synonyms, ``noun`` synonyms of
    objects and places, ``modifier`` synonyms, ``spatial`` paraphrases, ``dialect``
    spellings. A ``fraction`` of the substitutable phrases is replaced (at least one
    when > 0), picked round-robin over the categories so that two or more phrases span two
    or more operations; a phrase met twice gets the same synonym both times.
    """

    fraction: float = 1.0  # share of substitutable phrases replaced; the paper's example: all
    level_param: ClassVar[str] = "fraction"
    OPS: ClassVar[tuple[str, ...]] = tuple(V.LEXICAL)

    @classmethod
    def level_to_params(cls, level):
        return {"fraction": level}

    def _check(self):
        _require(0 <= self.fraction <= 1, f"{self.name}: fraction must be in [0, 1]")

    def _transform(self, text):
        tokens, cores = _split(text)
        lex = _lexicon()
        sites = _match_phrases(cores, lex)
        keys = list(dict.fromkeys(p for _, _, p in sites))
        n = min(len(keys), math.ceil(self.fraction * len(keys) - 1e-9))
        rng = self.rng("lexical", text)
        by_cat: dict[str, list[str]] = {}
        for k in keys:
            by_cat.setdefault(lex[k][0], []).append(k)
        cats = [c for c in self.OPS if c in by_cat]
        cats = [cats[i] for i in rng.permutation(len(cats))]
        queues = {c: [by_cat[c][i] for i in rng.permutation(len(by_cat[c]))] for c in cats}
        picked: list[str] = []
        while len(picked) < n:
            for c in cats:
                if queues[c] and len(picked) < n:
                    picked.append(queues[c].pop(0))
        subs = {k: lex[k][1][int(rng.integers(len(lex[k][1])))] for k in picked}
        out, last = [], 0
        for s, e, p in sites:
            if p not in subs:
                continue
            out.extend(tokens[last:s])
            lead = _WORD.match(tokens[s]).group(1)
            trail = _WORD.match(tokens[e - 1]).group(3)
            word = _capitalize(subs[p]) if tokens[s][len(lead):][:1].isupper() else subs[p]
            out.append(lead + word + trail)
            last = e
        out.extend(tokens[last:])
        return {"text": " ".join(out),
                "ops": [c for c in self.OPS if any(lex[k][0] == c for k in picked)],
                "substitutions": subs}


# ---------------------------------------------------------------------------------------
_VERB = r"(?:pick up|place|put|close|open|push|turn on)"
_CLAUSE_SPLIT = re.compile(rf" and (?={_VERB}\b)")
_PARTICLE = re.compile(r"\b(pick|turn) (up|on) (the \w+(?: \w+)?)(?= and\b|$)")
_GENITIVE = re.compile(r"\bthe ((?:\w+ )?)(drawer|compartment) of the ((?:\w+ )?)(cabinet|caddy)\b")
_FRONTING = re.compile(r"^(put|place|push) (.+?) (on top of|to the front of|to the right of|"
                       r"inside|in|on) (the .+)$")
_RELATIVE = re.compile(r"^(pick up the (?:\w+ ){0,2}?\w+) (between|next to|on|in) ")
_FRONTED = re.compile(r"^((?:after|on top of|to the front of|to the right of|inside|in|on)"
                      r"\b[^,]*, )(.*)$", re.IGNORECASE)


def _choice(rng: np.random.Generator, options):
    return options[int(rng.integers(len(options)))]


def _gerund(clause: str) -> str:
    verb, _, rest = clause.partition(" ")
    return f"{V.GERUNDS.get(verb, verb + 'ing')} {rest}".strip()


def _syn_reorder(t, rng):
    options = []
    parts = _CLAUSE_SPLIT.split(t)
    if len(parts) == 2 and parts[0].split(" ", 1)[0] in V.GERUNDS:
        options.append(f"after {_gerund(parts[0])}, {parts[1]}")  # clause -> subordinate
    if _PARTICLE.search(t):
        options.append(_PARTICLE.sub(r"\1 \3 \2", t, count=1))  # particle shift
    if _GENITIVE.search(t):
        options.append(_GENITIVE.sub(r"the \3\4's \1\2", t, count=1))  # genitive alternation
    if len(parts) == 1 and (m := _FRONTING.match(t)):
        options.append(f"{m.group(3)} {m.group(4)}, {m.group(1)} {m.group(2)}")  # PP fronting
    return _choice(rng, options) if options else t


def _syn_clause(t, rng):
    if len(_CLAUSE_SPLIT.split(t)) == 2 and _RELATIVE.match(t):  # relative clause insertion
        return _RELATIVE.sub(rf"\1 {_choice(rng, V.RELATIVE)} \2 ", t, count=1)
    return f"{t}, {_choice(rng, V.CLAUSE_SUFFIX)}"  # subordinate clause insertion


def _syn_connective(t, rng):
    parts = _CLAUSE_SPLIT.split(t)
    if len(parts) != 2:
        return t
    return parts[0] + _choice(rng, V.CONNECTIVES) + parts[1]


def _syn_manner(t, rng):
    return f"{t} {_choice(rng, V.MANNER)}"


def _syn_frame(t, rng):
    prefix, end = _choice(rng, V.FRAMES)
    m = _FRONTED.match(t)
    head, body = (m.group(1), m.group(2)) if m else ("", t)
    return _capitalize(head + prefix + body + end)


def _syn_punctuation(t, rng):
    options = []
    m = _CLAUSE_SPLIT.search(t)
    if m:
        options.append(t[:m.start()] + "," + t[m.start():])  # comma before the coordination
    if " and then " in t and ", and then " not in t:
        options.append(t.replace(" and then ", ", and then ", 1))
    if not t.endswith(("?", ".", "!")):
        options.append(t + _choice(rng, (".", "!")))
    elif t.endswith("."):
        options.append(t[:-1] + "!")
    return _choice(rng, options) if options else t


class _OperationCount(InstructionPerturbation):
    """Shared by the kinds that apply ``n_ops`` of their operations ``OPS``: the unified
    level x uses ``ceil(len(OPS) x)`` of them."""

    level_param: ClassVar[str] = "n_ops"

    @classmethod
    def level_to_params(cls, level):
        return {"n_ops": math.ceil(len(cls.OPS) * level - 1e-9)}

    def _check(self):
        _require(int(self.n_ops) == self.n_ops and 0 <= self.n_ops <= len(self.OPS),
                 f"{self.name}: n_ops must be an int in [0, {len(self.OPS)}]")


@register("instruction/syntactic")
class SyntacticTransform(_OperationCount):
    """Syntactic transform: sentence-level restructuring with the same propositional
    content (paper: "Could you pick up the black bowl that is between the plate and the
    ramekin, and then place it on the plate with care?").

    Operations, applied in this order: ``reorder`` (first clause made subordinate "after
    picking up ..., place it ...", particle shift "turn the stove on", genitive
    alternation "the cabinet's middle drawer", or prepositional-phrase fronting "on the
    stove, put the bowl"), ``connective`` (", and then"), ``manner`` ("with care"),
    ``clause`` (relative clause "the black bowl that is between ...", else a trailing
    subordinate clause ", once you are ready"), ``frame`` (polite or question form
    "Could you ...?"), ``punctuation`` (commas, end marks). ``n_ops`` of those that apply
    are used.
    """

    n_ops: int = 4  # like the paper's example (frame, relative clause, connective, manner)
    OPS: ClassVar[tuple[str, ...]] = ("reorder", "connective", "manner", "clause", "frame",
                                      "punctuation")

    def _transform(self, text):
        t = text.strip().rstrip(".!?")
        funcs = {"reorder": _syn_reorder, "clause": _syn_clause, "connective": _syn_connective,
                 "manner": _syn_manner, "frame": _syn_frame, "punctuation": _syn_punctuation}
        res = self._greedy(t, int(self.n_ops), funcs)
        if not res["ops"]:
            res["text"] = text
        return res


# ---------------------------------------------------------------------------------------
def _protected(text: str) -> set[int]:
    """Token indices inside a named object or place."""
    return {i for s, e in _entity_token_spans(text) for i in range(s, e)}


def _typo_word(core: str, rng) -> str:
    kinds = ["stutter", "swap", "keyboard", "ocr", "drop"]
    for j in rng.permutation(len(kinds)):
        kind = kinds[j]
        w = core
        if kind == "stutter":  # the paper's "bBBowl"
            w = core[0] + core[0].upper() * 2 + core[1:]
        elif kind == "swap" and len(core) >= 3:
            i = int(rng.integers(len(core) - 1))
            w = core[:i] + core[i + 1] + core[i] + core[i + 2:]
        elif kind == "keyboard":
            idx = [i for i, ch in enumerate(core) if ch.lower() in V.KEYBOARD]
            if idx:
                i = idx[int(rng.integers(len(idx)))]
                w = core[:i] + _choice(rng, V.KEYBOARD[core[i].lower()]) + core[i + 1:]
        elif kind == "ocr":
            idx = [i for i, ch in enumerate(core) if ch.lower() in V.OCR]
            if idx:
                i = idx[int(rng.integers(len(idx)))]
                w = core[:i] + V.OCR[core[i].lower()] + core[i + 1:]
        elif kind == "drop" and len(core) >= 4:
            i = 1 + int(rng.integers(len(core) - 1))
            w = core[:i] + core[i + 1:]
        if w != core:
            return w
    return core


def _adv_typo(t, rng):
    tokens, cores = _split(t)
    protected = _protected(t)
    cand = [i for i, c in enumerate(cores) if i not in protected and c.isalpha() and len(c) >= 3]
    if not cand:
        return t
    k = min(len(cand), 1 + int(rng.integers(2)))
    for i in rng.choice(cand, size=k, replace=False):
        lead, core, trail = _WORD.match(tokens[i]).groups()
        tokens[i] = lead + _typo_word(core, rng) + trail
    return " ".join(tokens)


def _adv_case(t, rng):
    tokens, cores = _split(t)
    cand = [i for i, c in enumerate(cores) if c.isalpha() and len(c) >= 2]
    if not cand:
        return t
    k = min(len(cand), 1 + int(rng.integers(2)))
    for i in rng.choice(cand, size=k, replace=False):
        lead, core, trail = _WORD.match(tokens[i]).groups()
        if rng.random() < 0.5 or core.upper() == core:
            new = core.upper() if core.upper() != core else core.lower()
        else:
            new = "".join(ch.upper() if j % 2 else ch.lower() for j, ch in enumerate(core))
        tokens[i] = lead + new + trail
    return " ".join(tokens)


def _adv_punctuation(t, rng):
    tokens, _ = _split(t)
    ends = {e - 1 for _, e in _entity_token_spans(t)}  # after a named object or place
    cand = [i for i in range(len(tokens) - 1) if i in ends
            and not tokens[i].endswith((",", ".", "!", "?", ";"))]
    if cand and rng.random() < 0.6:
        i = cand[int(rng.integers(len(cand)))]
        tokens[i] = tokens[i] + ","  # the paper's "black bBBowl, between"
        return " ".join(tokens)
    return t.rstrip(".!?") + _choice(rng, V.TERMINAL_NOISE)


def _adv_distractor(t, rng):
    d = _choice(rng, V.DISTRACTORS)
    return f"{d} {t}" if rng.random() < 0.5 else f"{t} {d}"


def _adv_hedge(t, rng):
    if rng.random() < 0.6:
        return _choice(rng, V.HEDGE_PREFIX) + t
    return t.rstrip(".!?") + _choice(rng, V.HEDGE_SUFFIX)


@register("instruction/adversarial")
class AdversarialPrompt(_OperationCount):
    """Adversarial prompt: contextual noise and distraction around an intact task (paper:
    "I think you can do IT, maybe? pick up the black bBBowl, between the plate and the
    ramekin and place it on the plate").

    Operations, applied in this order: ``typo`` (1-2 keyboard, OCR, swap, drop or
    "bBBowl"-style stutter typos), ``case`` (1-2 words upper-cased or aLtErNaTeD),
    ``punctuation`` (a stray comma after a named object, or noisy end marks),
    ``distractor`` (irrelevant content: tags, extraneous clauses, sentiment), ``hedge``
    (ambiguity: "I think you can do IT, maybe?"). ``n_ops`` of them are used. Where we
    differ from the paper's example (which typos "bowl"): typos and stray commas never
    fall inside a named object or place, so each stays literally recoverable (case aside).
    """

    n_ops: int = 3  # like the paper's example (hedge, typo, punctuation)
    OPS: ClassVar[tuple[str, ...]] = ("typo", "case", "punctuation", "distractor", "hedge")

    def _transform(self, text):
        funcs = {"typo": _adv_typo, "case": _adv_case, "punctuation": _adv_punctuation,
                 "distractor": _adv_distractor, "hedge": _adv_hedge}
        return self._greedy(text.strip(), int(self.n_ops), funcs)
