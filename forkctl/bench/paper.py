"""The published figures we compare against: appendices 2–4 of the first seed paper.

Success fractions of the paper's CNN-LSTM agent over 5 attempts per situation
("Leveraging human expert knowledge to automate forklift truck driving"), keyed by
grid name, then pallet position ``(x, y)``, then orientation in degrees.
"""

from __future__ import annotations

from forkctl.world.situations import KNOWN_ORIENTATIONS, UNKNOWN_ORIENTATIONS


def _row(orientations, values) -> dict[float, float]:
    return {float(t): v for t, v in zip(orientations, values, strict=True)}


PAPER_CNN_LSTM: dict[str, dict[tuple[float, float], dict[float, float]]] = {
    "known": {
        (0.0, -10.0): _row(
            KNOWN_ORIENTATIONS,
            [
                0.2,
                0.6,
                0.8,
                0.8,
                0.4,
                0.2,
                0.8,
                0.4,
                0.6,
                1,
                0.8,
                0.6,
                0.6,
                0.8,
                1,
                0.6,
                1,
                0.6,
                0.8,
            ],
        ),
        (-5.0, -10.0): _row(
            KNOWN_ORIENTATIONS,
            [0.6, 0.8, 0.4, 0.8, 0.6, 0.2, 1, 0.8, 0.6, 0.8, 1, 1, 0.8, 1, 0.8, 0.8, 0, 1, 1],
        ),
        (5.0, -10.0): _row(
            KNOWN_ORIENTATIONS,
            [0, 0, 0, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0, 0, 0.4, 0.4, 0.2, 0.2, 0.6, 0.2, 0.2, 0.2],
        ),
    },
    "unknown-position": {
        (-2.5, -10.0): _row(
            KNOWN_ORIENTATIONS,
            [0.8, 1, 1, 1, 1, 0.8, 0.4, 1, 1, 1, 1, 1, 0.8, 0.4, 1, 1, 0.6, 0.6, 0.6],
        ),
    },
    "unknown-both": {
        (-2.5, -10.0): _row(
            UNKNOWN_ORIENTATIONS,
            [1, 1, 1, 1, 1, 0.8, 0.8, 1, 0.8, 1, 1, 1, 0.8, 1, 1, 0.6, 0.6, 0.2],
        ),
    },
}
"""Appendices 2 (known), 3 (unknown position) and 4 (unknown position and orientation)."""


def paper_success_rate(grid: str) -> float:
    """The paper agent's overall success fraction on ``grid``."""
    cells = [v for row in PAPER_CNN_LSTM[grid].values() for v in row.values()]
    return sum(cells) / len(cells)
