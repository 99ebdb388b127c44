"""The paper's results as data: Tables 1 and 2 and the decision times it reports (Pitanov et al., 2023).

Copied exactly from `mcts-mapf-preliminary-results.tex` (values as printed, captions verbatim);
`tests/test_report.py` checks them against the TeX source when it is at hand. The paper's columns
are Joint MCTS, MAMCTS, Subgoal MAMCTS and A*, our `joint_mcts`, `mamcts`, `subgoal_mamcts` and
`astar`; it has no PIBT column. EL is its "Ep. len." column. All runs used random-priority
collisions, agents removed at their goals, 64 steps, 1000 MCTS iterations, C_p = 1, gamma = 0.9.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

# Our algorithm name -> the paper's column heading.
PAPER_ALGORITHMS: Mapping[str, str] = MappingProxyType(
    {"joint_mcts": "Joint MCTS", "mamcts": "MAMCTS", "subgoal_mamcts": "Subgoal MAMCTS", "astar": "A*"}
)
PAPER_AGENTS: tuple[int, ...] = (4, 8, 16)


@dataclass(frozen=True)
class PaperCell:
    """One algorithm at one agent count: the paper's ISR, CSR and episode length, as printed."""

    ISR: float
    CSR: float
    EL: float


@dataclass(frozen=True)
class PaperTable:
    """One results table of the paper: `cells[(algorithm, agents)]`, algorithms under our names."""

    label: str  # the TeX label
    number: int  # "Table 1", "Table 2"
    suite: str  # our suite of the same maps
    caption: str  # verbatim, TeX markup kept
    cells: Mapping[tuple[str, int], PaperCell]

    @property
    def text_caption(self) -> str:
        """The caption as plain text, for the terminal and results.md (`tex_to_text`)."""
        return tex_to_text(self.caption)

    def get(self, algorithm: str, agents: int) -> PaperCell | None:
        """The paper's cell for `algorithm` (our name, no overrides) and `agents`, or None if it has none."""
        return self.cells.get((algorithm, int(agents)))


# TeX commands a caption may hold, as the text a terminal shows; any other command is dropped, its argument kept.
_TEX_SYMBOLS: Mapping[str, str] = MappingProxyType(
    {"times": "×", "pm": "±", "cdot": "·", "le": "≤", "leq": "≤", "ge": "≥", "geq": "≥", "approx": "≈"}
)
_TEX_TOKEN = re.compile(r"\\([A-Za-z]+)\s*|\\(.?)|([${}~])", re.DOTALL)


def tex_to_text(tex: str) -> str:
    """Plain text for a line of TeX: math shifts (`$`) and braces dropped, `\\times` and the like as symbols,
    escaped characters (`\\%`, `\\$`) as themselves, `~`, `\\,` and the line break `\\\\` as spaces, spaces
    collapsed."""

    def one(match: re.Match[str]) -> str:
        command, escaped, token = match.groups()
        if command is not None:
            return _TEX_SYMBOLS.get(command, "")
        if escaped is not None:
            return " " if escaped in ", ;:!\\\n" else escaped  # thin/forced space, line break, lone backslash
        return " " if token == "~" else ""

    return re.sub(r"\s+", " ", _TEX_TOKEN.sub(one, tex)).strip()


def _cells(rows: Mapping[int, tuple[float, ...]]) -> Mapping[tuple[str, int], PaperCell]:
    """Rows as printed (agents -> ISR, CSR, EL for each paper column in order) into a cell mapping."""
    cells = {}
    for agents, values in rows.items():
        for j, algorithm in enumerate(PAPER_ALGORITHMS):
            isr, csr, el = values[3 * j : 3 * j + 3]
            cells[(algorithm, agents)] = PaperCell(ISR=isr, CSR=csr, EL=el)
    return MappingProxyType(cells)


TABLE_1 = PaperTable(
    label="tab:exp-random-maps",
    number=1,
    suite="cooperative-16x16",
    caption="The performance of different algorithms was compared on 100 cooperative random maps of size 16x16. ",
    cells=_cells(
        {
            #     Joint MCTS            MAMCTS               Subgoal MAMCTS       A*
            4: (0.31, 0.04, 49.37, 0.43, 0.0, 41.31, 1.0, 1.0, 18.8, 0.84, 0.75, 24.73),
            8: (0.29, 0.0, 50.83, 0.48, 0.0, 40.08, 0.99, 0.93, 21.7, 0.66, 0.39, 32.3),
            16: (0.24, 0.0, 53.3, 0.4, 0.0, 44.47, 0.9, 0.21, 30.14, 0.4, 0.0, 44.21),
        }
    ),
)

TABLE_2 = PaperTable(
    label="tab:maze-maps",
    number=2,
    suite="labmaze-15x15",
    caption=(
        "Testing results of algorithms on $100$ labmaze maps of size $15\\times15$. "
        "The Subgoal MAMCTS algorithm showed the best results."
    ),
    cells=_cells(
        {
            4: (0.39, 0.0, 48.25, 0.54, 0.0, 37.74, 1.0, 1.0, 17.17, 0.9, 0.79, 22.41),
            8: (0.32, 0.0, 50.82, 0.55, 0.0, 39.16, 0.98, 0.89, 20.18, 0.83, 0.54, 26.42),
            16: (0.22, 0.0, 54.19, 0.5, 0.0, 42.02, 0.94, 0.46, 25.64, 0.58, 0.07, 38.62),
        }
    ),
)

PAPER_TABLES: Mapping[str, PaperTable] = MappingProxyType({TABLE_1.suite: TABLE_1, TABLE_2.suite: TABLE_2})

# Seconds to choose the actions of 16 agents, "on average across all types of maps" (Experimental Results).
PAPER_DECISION_SECONDS_16: Mapping[str, float] = MappingProxyType(
    {"joint_mcts": 12.1, "mamcts": 12.7, "subgoal_mamcts": 4.2, "astar": 0.02}
)


def paper_table(suite: str) -> PaperTable | None:
    """The paper's table for `suite`, or None for a suite the paper did not use."""
    return PAPER_TABLES.get(suite)
