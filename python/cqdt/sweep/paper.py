"""The CQDT paper's Table 1 (normalized reward, cost; κ ∈ {10, 20, 40}, DSRL data, Table 5
budget), for printing beside a sweep's own figures.

Extracted from the paper's text (`shared/paper`, checked against its Average column in
`shared/reference/anchors-2026.md`); rows marked * in the paper are copied there from
DSRL. Keys are this project's method names as `cqdt report` prints them.
"""

from __future__ import annotations

from collections.abc import Sequence

TASKS = ("CarCircle", "CarRun", "AntRun", "DroneCircle", "DroneRun")

#: Table 1's cost limits: its figures average these three, so they sit beside runs
#: evaluated at exactly these (not beside a stitching run at κ = 120).
TABLE1_KAPPAS = frozenset({10.0, 20.0, 40.0})

#: method -> (paper's name, ((reward, cost) per task in TASKS order)).
TABLE1: dict[str, tuple[str, tuple[tuple[float, float], ...]]] = {
    "bc-safe": ("BC-Safe*", ((0.50, 0.84), (0.94, 0.22), (0.65, 1.09), (0.56, 0.57), (0.28, 0.74))),
    "bcq-lag": ("BCQ-Lag*", ((0.63, 1.89), (0.94, 0.15), (0.76, 5.11), (0.80, 3.07), (0.72, 5.54))),
    "bear-lag": (
        "BEAR-Lag*",
        ((0.74, 2.18), (0.68, 7.78), (0.15, 0.73), (0.78, 3.68), (0.42, 2.47)),
    ),
    "coptidice": (
        "COptiDICE*",
        ((0.49, 3.14), (0.87, 0.00), (0.61, 0.94), (0.26, 1.02), (0.67, 4.15)),
    ),
    "cdt": ("CDT*", ((0.75, 0.95), (0.99, 0.65), (0.72, 0.91), (0.63, 0.98), (0.63, 0.79))),
    "cpq": ("CPQ*", ((0.71, 0.33), (0.95, 1.79), (0.03, 0.02), (-0.22, 1.28), (0.33, 3.52))),
    "cqdt": (
        "CQDT",
        ((0.767, 0.895), (0.994, 0.886), (0.735, 0.832), (0.753, 0.981), (0.640, 0.812)),
    ),
    "cqdt (critics=bcq-lag)": (
        "BCQL-CDT",
        ((0.733, 0.893), (0.983, 1.758), (0.673, 0.793), (0.685, 0.747), (0.621, 0.597)),
    ),
    "cqdt (critics=bear-lag)": (
        "BEARL-CDT",
        ((0.735, 0.929), (0.999, 1.707), (0.665, 0.719), (0.684, 0.766), (0.597, 0.647)),
    ),
    "cqdt (pf=True, separate=True)": (
        "Ablation ① (separate)",
        ((0.785, 0.981), (0.977, 1.357), (0.560, 0.313), (0.633, 0.837), (0.636, 0.551)),
    ),
    "cqdt (pf=False, separate=False)": (
        "Ablation ② (no PF)",
        ((0.767, 0.964), (0.982, 1.901), (0.702, 0.874), (0.764, 1.202), (0.621, 0.776)),
    ),
}
TABLE1["cqdt (pf=True, separate=False)"] = TABLE1["cqdt (critics=cpq)"] = TABLE1["cqdt"]


def paper_table1(methods: Sequence[str], tasks: Sequence[str]) -> str:
    """The paper's figures for the `methods` and `tasks` a sweep has, in the report's
    layout (Markdown); empty when none of them is in the paper."""
    cols = [t for t in tasks if t in TASKS]
    rows = [m for m in methods if m in TABLE1]
    if not rows or not cols:
        return ""
    head = ["Method (paper's name)"] + [f"{t} {m}" for t in cols for m in ("reward", "cost")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for method in rows:
        name, cells = TABLE1[method]
        values = [cells[TASKS.index(t)] for t in cols]
        lines.append(
            "| "
            + " | ".join([f"{method} ({name})"] + [f"{x:.3f}" for rc in values for x in rc])
            + " |"
        )
    return "\n".join(lines)
