"""What the study's analysis, its report and the power analysis share: the tidy tables the mixed models fit,
the models (:func:`lmm`), and p-values and F tests written as a paper writes them."""

from __future__ import annotations

import numpy as np

from ..errors import AsqError

POSITIONS = ("numeric", "factor", "none")
#: the model each ``position`` fits
MODELS = {"numeric": "outcome ~ condition + position + (1 | participant), position numeric (1, 2, …: the place in "
                     "the order), REML",
          "factor": "outcome ~ condition + factor(position) + (1 | participant), REML",
          "none": "outcome ~ condition + (1 | participant), REML"}


def check_position(position: str) -> None:
    """A one-line error unless ``position`` is one of :data:`POSITIONS`."""
    if position not in POSITIONS:
        raise AsqError(f"position must be {', '.join(POSITIONS)}, not {position!r}")


def mean_over_tasks(rows: list[dict], value: str) -> dict[str, list]:
    """participant × condition means of ``value`` over tasks, as a tidy table for the LMM."""
    cells: dict[tuple, list[float]] = {}
    for r in rows:
        cells.setdefault((r["participant"], r["condition"], r["position"]), []).append(float(r[value]))
    keys = sorted(cells)
    return {"participant": [str(k[0]) for k in keys], "condition": [k[1] for k in keys],
            "position": [k[2] for k in keys], value: [float(np.mean(cells[k])) for k in keys]}


def lmm(table: dict[str, list], outcome: str, levels: tuple[str, ...], engine: str,
        position: str = "numeric") -> dict:
    """The model on one outcome, with position as ``position`` says (:data:`MODELS`); a table it cannot fit (a
    constant outcome, one participant) is reported as ``{"error": why}`` so the rest of the analysis goes on."""
    from ..stats.mixed import fit_lmm

    check_position(position)
    present = tuple(level for level in levels if level in table["condition"])
    numeric = ("position",) if position == "numeric" else ()
    factors = ("position",) if position == "factor" else ()
    try:
        if engine == "r":
            from ..stats.r_engine import fit_lmm_r

            return fit_lmm_r(table, outcome, "participant", "condition", numeric, present, factor_covariates=factors)
        return fit_lmm(table, outcome, "participant", "condition", numeric, present, factor_covariates=factors)
    except AsqError as exc:
        if engine == "r" and "needs R" in str(exc):
            raise
        return {"outcome": outcome, "error": str(exc)}


def p_text(p: float) -> str:
    """A p-value as a paper writes it: ``p < .001`` or ``p = .034``."""
    if p < 0.001:
        return "p < .001"
    return f"p = {p:.3f}".replace("0.", ".", 1)


def f_text(anova: dict | None) -> str:
    """An F test as a paper writes it, ``F(2, 21.37) = 1.50, p = .247``; ``not fitted`` for none."""
    if anova is None:
        return "not fitted"
    den = f"{anova['den_df']:.2f}".rstrip("0").rstrip(".")
    return f"F({anova['num_df']:.0f}, {den}) = {anova['F']:.2f}, {p_text(anova['p'])}"
