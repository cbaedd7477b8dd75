"""The README's Table 2 and roll-margins tables, generated from what the commands print.

    python docs/paper_tables.py           # print both blocks
    python docs/paper_tables.py --write   # replace them in README.md

``swarm paper --json`` and ``swarm margins --json`` (its ``paper_roll`` block) on the
paper's scenario are read back (strict JSON: a figure that does not exist is null) and
laid out by the commands' own text tables, ``swarm.analysis.paper.table`` and
``swarm.analysis.margins.roll.table``, each between its markers in README.md
(``<!-- paper-table: begin -->`` ... ``<!-- paper-table: end -->``, likewise
``margins-table``). ``tests/test_published.py`` checks that README.md holds these
blocks, to the printed digits, and that the figures its prose quotes are these.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import readme_blocks

from swarm import cli
from swarm.analysis import paper
from swarm.analysis.margins import roll as margins
from swarm.analysis.margins.inner import inner_table

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "paper_step.toml"
BLOCKS = ("paper-table", "margins-table", "margins-inner")
# The README's prose quotes the margins with a faster motor too (--motor-tau 0.005).
FAST_MOTOR_TAU_S = 0.005


def command_json(*argv: str) -> dict:
    """What ``swarm ARGV --json`` prints, read back."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main([*argv, "--json"])
    if rc != 0:
        raise RuntimeError(f"swarm {' '.join(argv)} --json exited with {rc}")
    return json.loads(out.getvalue())


def results() -> dict[str, dict]:
    """``swarm paper --json`` and the roll block (``paper_roll``) of ``swarm margins
    --no-plots --json`` (the default motor lag) and of ``swarm margins --motor-tau 0.005
    --no-plots --json``, all on the paper's scenario."""
    inner = command_json("margins", str(SCENARIO), "--no-plots")
    return {"paper": command_json("paper", str(SCENARIO)),
            "margins": inner["paper_roll"], "inner": inner,
            "margins_fast_motor": command_json(
                "margins", str(SCENARIO), "--no-plots",
                "--motor-tau", f"{FAST_MOTOR_TAU_S:g}")["paper_roll"]}


def blocks(res: dict[str, dict]) -> dict[str, str]:
    """The README blocks' contents (text tables in fences) from :func:`results`."""
    # The "why rows differ" notes are the README's own bullets, with their figures checked.
    return {"paper-table": f"```\n{paper.table(res['paper'], with_notes=False)}\n```",
            "margins-table": f"```\n{margins.table(res['margins'])}\n```",
            "margins-inner": f"```\n{inner_table(res['inner'])}\n```"}


def main() -> None:
    readme_blocks.main(__doc__, lambda: blocks(results()))

if __name__ == "__main__":
    main()
