"""``asq stats lmm``: a mixed model as lme4/lmerTest/emmeans report it."""

from __future__ import annotations

import argparse
import json

from ..errors import AsqError
from .arguments import names


def cmd_stats_lmm(args: argparse.Namespace) -> int:
    from ..files import read_table
    from ..stats.mixed import design, fit_lmm

    table = read_table(args.table)
    factor_covariates = names(args.factor_covariates)
    if args.covariates is None:  # the default, position, gives way when it is a factor covariate
        covariates = () if "position" in factor_covariates else ("position",)
    else:
        covariates = names(args.covariates)
    levels = tuple(v.strip() for v in args.levels.split(",")) if args.levels else None
    if levels is not None and args.factor in table:
        unknown = sorted(set(map(str, table[args.factor])) - set(levels))
        if unknown:
            raise AsqError(f"--levels does not name the factor's level(s) {', '.join(unknown)}")
    if args.engine == "r":
        from ..stats.r_engine import fit_lmm_r

        order = design(table, args.outcome, args.group, args.factor, covariates, levels, factor_covariates).levels
        result = fit_lmm_r(table, args.outcome, args.group, args.factor, covariates, order, factor_covariates)
    else:
        result = fit_lmm(table, args.outcome, args.group, args.factor, covariates, levels, factor_covariates)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    rhs = " + ".join([args.factor, *covariates, *(f"factor({c})" for c in factor_covariates), f"(1 | {args.group})"])
    a = result["anova"]
    print(f"{args.outcome} ~ {rhs}, REML ({args.engine}); {result['n']} observations, {result['groups']} groups")
    singular = " (a singular fit: the groups add no variance)" if result["variance"]["group"] == 0 else ""
    print(f"variance: {args.group} {result['variance']['group']:.6g}, residual "
          f"{result['variance']['residual']:.6g}{singular}")
    print(f"type III F({a['num_df']:g}, {a['den_df']:.2f}) = {a['F']:.3f}, p = {a['p']:.4g} (Satterthwaite)")
    averaged = ([f"{', '.join(covariates)} at the mean"] if covariates else []) + \
        ([f"averaged over {', '.join(factor_covariates)}"] if factor_covariates else [])
    print("estimated marginal means" + (f" ({'; '.join(averaged)})" if averaged else "") + ":")
    for e in result["emmeans"]:
        print(f"  {e['level']:<14} {e['emmean']:10.4f}  SE {e['se']:.4f}  df {e['df']:.2f}")
    print("pairwise contrasts, Tukey-adjusted:")
    for c in result["contrasts"]:
        print(f"  {c['contrast']:<24} {c['estimate']:9.4f}  SE {c['se']:.4f}  df {c['df']:.2f}  "
              f"t {c['t']:7.3f}  p {c['p']:.4g}")
    return 0


def add_stats(sub) -> None:
    stats_p = sub.add_parser("stats", help="statistics as a study paper reports them",
                             description="Mixed models as lme4/lmerTest/emmeans compute them.")
    stats_sub = stats_p.add_subparsers(dest="action", required=True, metavar="ACTION")
    lmm = stats_sub.add_parser("lmm", help="outcome ~ factor + covariates + factor covariates + (1 | group), REML",
                               description="Fit a random-intercept linear mixed model by REML; type-III F test "
                                           "of the factor (Satterthwaite df), estimated marginal means and "
                                           "Tukey-adjusted pairwise contrasts (each at its Satterthwaite df).")
    lmm.add_argument("--table", required=True, help="a tidy CSV, one row per observation")
    lmm.add_argument("--outcome", required=True, help="the numeric outcome column")
    lmm.add_argument("--group", default="participant", help="the random-intercept grouping (default: participant)")
    lmm.add_argument("--factor", default="condition", help="the factor tested (default: condition)")
    lmm.add_argument("--covariates", help="numeric covariates, comma-separated (default: position, unless "
                                          "--factor-covariates names it; '' for none)")
    lmm.add_argument("--factor-covariates", default="",
                     help="categorical nuisance covariates, comma-separated (treatment coding, R's factor(); "
                          "marginal means average over their levels with equal weights, as emmeans does), "
                          "e.g. --factor-covariates position for position as a factor")
    lmm.add_argument("--levels", help="the factor's levels in order, comma-separated (default: first appearance)")
    lmm.add_argument("--engine", choices=("python", "r"), default="python",
                     help="python (default) or r (Rscript with lme4, lmerTest, emmeans)")
    lmm.add_argument("--json", action="store_true", help="print one JSON document")
    lmm.set_defaults(func=cmd_stats_lmm)


COMMANDS = {"stats": add_stats}
