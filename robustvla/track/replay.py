"""Re-simulate an evaluated episode into a Rerun recording: episodes are seeded, so the cell's
params (``<cell>/cell.json``) and the episode's index (``<cell>/episodes/<index>.json``) give
the same episode again, now recorded (3D scene, both camera streams, actions)."""

from __future__ import annotations

import json
from pathlib import Path


def replay_episode(episode_record: str | Path, out: str | Path | None = None) -> tuple[Path, dict]:
    """Run the episode of ``episode_record`` again with a recording; returns the ``.rrd`` path
    (default ``<cell>/recordings/replay_<index>.rrd``) and the new episode record, whose
    ``success``, ``length`` and ``actions_digest`` match the stored ones when the episode is
    reproduced. Raises ``ValueError`` for a file that is not an episode record of a cell and
    ``RuntimeError`` when the re-run errs."""
    from robustvla.eval.harness import read_episode, run_episode  # imports the evaluation stack

    path = Path(episode_record)
    cell_json = path.parent.parent / "cell.json"
    if path.suffix != ".json" or path.parent.name != "episodes" or not path.is_file() or not cell_json.is_file():
        raise ValueError(f"{path} is not an episode record: expected <results>/<cell>/episodes/<index>.json next to <cell>/cell.json")
    try:
        index = int(path.stem)
    except ValueError:
        raise ValueError(f"{path} is not an episode record: its name must be the episode index, e.g. 00003.json") from None
    stored = read_episode(path, index)
    rrd = Path(out) if out is not None else path.parent.parent / "recordings" / f"replay_{index:05d}.rrd"
    record = run_episode(json.loads(cell_json.read_text()), index, record_path=str(rrd))
    if record["outcome"] == "error":
        raise RuntimeError(f"re-running episode {index} of {path.parent.parent.name} failed: {record['error']}")
    from robustvla.track.versions import machine_description

    record["machine"] = machine_description()
    record["reproduced"] = all(record.get(k) == stored.get(k) for k in ("success", "length", "actions_digest"))
    record["same_outcome"] = all(record.get(k) == stored.get(k) for k in ("success", "length"))
    record["recorded_on"] = stored.get("machine") or ""
    return rrd, record


def replay_verdict(record: dict) -> str:
    """How a replayed episode (:func:`replay_episode`) compares with its stored record, in words.

    Bit-equal actions mean "as recorded". The same outcome and length with other actions is what
    another CPU gives (floating-point order differs across machines: 4 Table 1 episodes re-run on
    an AMD EPYC after an Intel Xeon kept outcome and length, not the digest), so the machines are
    named; anything else means the code, its versions or the machine changed."""
    here = record.get("machine") or "this machine"
    there = record.get("recorded_on") or "a machine the record does not name"
    if record["reproduced"]:
        return "as recorded"
    if record.get("same_outcome"):
        where = f"recorded on {there}, re-run on {here}" if there != here else f"recorded and re-run on {here}"
        return f"same outcome and length, other actions ({where}: floating point differs across CPUs and library builds)"
    return f"NOT as recorded (recorded on {there}, re-run on {here}): the code, its versions or the machine changed since"
