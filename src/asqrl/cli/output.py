"""What several commands print: warnings and notes on stderr, a detection's posterior and variances."""

from __future__ import annotations

import sys


def warn(text: str) -> None:
    print(f"asq: warning: {text}", file=sys.stderr)


def note(text: str) -> None:
    print(f"asq: note: {text}", file=sys.stderr)


def bar(p: float, width: int = 24) -> str:
    filled = int(round(p * width))
    return "█" * filled + "·" * (width - filled)


def print_posterior(detection, limit: int = 8) -> None:
    print("Posterior over which features are underspecified:")
    labels = ["{" + ", ".join(hyp) + "}" if hyp else "{} (none)" for hyp, _ in detection.posterior[:limit]]
    width = max(map(len, labels))
    for label, (_, p) in zip(labels, detection.posterior[:limit]):
        print(f"  {label:<{width}}  {bar(p)} {p:.4f}")
    if len(detection.posterior) > limit:
        print(f"  ... {len(detection.posterior) - limit} more")


def print_variances(detection) -> None:
    width = max(len(n) for n in detection.names)
    print("Per feature: variance across demonstrations, P(underspecified):")
    for name, var, m in zip(detection.names, detection.variances, detection.marginals):
        print(f"  {name:<{width}}  variance {var:9.5f}   P = {m:.3f}")


def warn_floored(detection) -> None:
    """Name the features the detector could not judge (variance outside both reference fits)."""
    if detection.floored:
        warn(f"the variance of {', '.join(detection.floored)} lies outside both reference distributions, so the "
             "demonstrations say nothing about whether it was attended; it counts as specified by default")


def detection_json(detection) -> dict:
    return {
        "posterior": [{"features": list(h), "probability": p} for h, p in detection.posterior],
        "marginals": dict(zip(detection.names, map(float, detection.marginals))),
        "variances": dict(zip(detection.names, map(float, detection.variances))),
        "floored": list(detection.floored),
        "detector": detection.detector,
        **({"hypotheses_scored": detection.scored} if detection.detector == "joint" else {}),
    }
