"""The same mixed model in R (lme4, lmerTest, emmeans), run through ``Rscript``: the oracle for the Python engine.

R is given the table as a CSV file in a private temporary folder and prints the
numbers with 17 significant digits, in the JSON shape of :func:`asqrl.stats.fit_lmm`.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..errors import AsqError

SCRIPT = r"""
suppressPackageStartupMessages({library(lme4); library(lmerTest); library(emmeans)})
args <- commandArgs(trailingOnly = TRUE)
d <- read.csv(args[1], stringsAsFactors = FALSE, check.names = FALSE, encoding = "UTF-8")
outcome <- args[2]; group <- args[3]; factor_name <- args[4]
levels <- strsplit(args[5], "\x1f", fixed = TRUE)[[1]]
split_arg <- function(x) if (nchar(x) > 0) strsplit(x, "\x1f", fixed = TRUE)[[1]] else character(0)
covs <- c(split_arg(args[6]), split_arg(args[7]))
d[[factor_name]] <- factor(d[[factor_name]], levels = levels)
d[[group]] <- factor(d[[group]])
for (v in split_arg(args[7])) d[[v]] <- factor(d[[v]])
rhs <- paste(c(paste0("`", factor_name, "`"), if (length(covs)) paste0("`", covs, "`"), paste0("(1 | `", group, "`)")),
             collapse = " + ")
m <- lmer(as.formula(paste0("`", outcome, "` ~ ", rhs)), data = d, REML = TRUE)
a <- anova(m, type = 3, ddf = "Satterthwaite")
row <- which(rownames(a) == factor_name)
# the Satterthwaite dfs of the eigen-directions of the factor's L C L', largest eigenvalue first
cols <- which(attr(model.matrix(m), "assign") == which(attr(terms(m), "term.labels") == factor_name))
P <- eigen(as.matrix(vcov(m))[cols, cols, drop = FALSE], symmetric = TRUE)$vectors
nu <- vapply(seq_along(cols), function(k) { l <- numeric(length(fixef(m))); l[cols] <- P[, k]
  contest1D(m, l)$df }, numeric(1))
vc <- as.data.frame(VarCorr(m))
emm <- emmeans(m, as.formula(paste0("~ `", factor_name, "`")), lmer.df = "satterthwaite")
es <- summary(emm)
ps <- summary(pairs(emm, adjust = "tukey"))
num <- function(x) sprintf("%.17g", x)
cat("{")
cat(sprintf('"n": %d, "groups": %d, ', nrow(d), nlevels(d[[group]])))
cat(sprintf('"variance": {"group": %s, "residual": %s}, ', num(vc$vcov[vc$grp == group]), num(sigma(m)^2)))
cat(sprintf('"anova": {"F": %s, "num_df": %s, "den_df": %s, "p": %s, "nu": [%s]}, ', num(a[row, "F value"]),
            num(a[row, "NumDF"]), num(a[row, "DenDF"]), num(a[row, "Pr(>F)"]), paste(num(nu), collapse = ", ")))
cat('"emmeans": [')
cat(paste(sprintf('{"level": "%s", "emmean": %s, "se": %s, "df": %s}', as.character(es[[1]]), num(es$emmean),
                  num(es$SE), num(es$df)), collapse = ", "))
cat('], "contrasts": [')
cat(paste(sprintf('{"contrast": "%s", "estimate": %s, "se": %s, "df": %s, "t": %s, "p": %s}',
                  as.character(ps$contrast), num(ps$estimate), num(ps$SE), num(ps$df), num(ps$t.ratio),
                  num(ps$p.value)), collapse = ", "))
cat("]}\n")
"""


def r_available() -> bool:
    return shutil.which("Rscript") is not None


def fit_lmm_r(table: dict[str, list], outcome: str, group: str, factor: str, covariates: tuple[str, ...],
              levels: tuple[str, ...], factor_covariates: tuple[str, ...] = ()) -> dict:
    """Fit the model in R (each factor covariate as ``factor(d[[c]])``); the result in the shape of
    :func:`asqrl.stats.fit_lmm`."""
    if not r_available():
        raise AsqError("--engine r needs R with lme4, lmerTest and emmeans (Debian: apt-get install r-base-core "
                       "r-cran-lme4 r-cran-lmertest r-cran-emmeans)")
    columns = [outcome, group, factor, *covariates, *factor_covariates]
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / "table.csv"
        with open(path, "w", newline="", encoding="utf-8") as handle:
            out = csv.writer(handle)
            out.writerow(columns)
            out.writerows(zip(*(table[c] for c in columns)))
        script = Path(scratch) / "model.R"
        script.write_text(SCRIPT, encoding="utf-8")
        result = subprocess.run(["Rscript", "--vanilla", str(script), str(path), outcome, group, factor,
                                 "\x1f".join(levels), "\x1f".join(covariates), "\x1f".join(factor_covariates)],
                                capture_output=True, encoding="utf-8", errors="replace", timeout=300)
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["R failed"])[-1]
        raise AsqError(f"R could not fit the model: {last}")
    data = json.loads(result.stdout)
    return {"outcome": outcome, **data}
