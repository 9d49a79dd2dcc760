"""Argument types and the arguments several commands share (run resources, the detector, the language model)."""

from __future__ import annotations

import argparse
import math
import os
import sys

from ..errors import AsqError

DEFAULT_BETA = 50.0  # detect --pool: the reference demonstrators' β (the paper's Grid); --env uses its own β_ref
ARM_ENVIRONMENTS = ("jaco", "jaco8", "jaco-plain", "franka")


def int_at_least(least: int):
    """An argparse type: an integer >= ``least`` (so a bad value is the subcommand's usage error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be at least {least}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


positive_float.__name__ = "number"


def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (0.0 <= value <= 1.0):  # also refuses nan
        raise argparse.ArgumentTypeError(f"must be a probability between 0 and 1, got {text}")
    return value


probability.__name__ = "probability"


def method_list(text: str) -> tuple[str, ...]:
    """``--methods``: names separated by commas; a list starting with ``+`` adds to the paper's five."""
    from ..methods import parse_methods

    try:
        return parse_methods(text)
    except AsqError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


method_list.__name__ = "method list"


def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """``--methods`` and ``--answer-error``: which methods a sweep runs (the opt-in ASQ-AskFirst among them)."""
    parser.add_argument("--methods", type=method_list, metavar="LIST",
                        help="methods to run, comma-separated (ASQ, ASQ-Unweighted, Random-Demo, Random-Feat, "
                             "Oracle, ASQ-AskFirst); a list starting with + adds to the five, e.g. +ASQ-AskFirst "
                             "(default: the paper's five; β is tuned for ASQ whichever are run)")
    parser.add_argument("--answer-error", type=probability, default=0.0, metavar="P",
                        help="ASQ-AskFirst: probability that the simulated person answers a yes/no question "
                             "'does this feature matter?' wrongly (default: 0)")


def chosen_methods(args: argparse.Namespace) -> tuple[str, ...]:
    """The methods of ``--methods``, the paper's five when it is not given."""
    from ..methods import METHODS

    return METHODS if args.methods is None else args.methods


def beta(text: str) -> float | str:
    """``auto`` or a positive number."""
    return "auto" if text.strip().lower() == "auto" else positive_float(text)


beta.__name__ = "number or auto"


def goal(text: str):
    """Three numbers x,y,z (a point in the robot's base frame, m), as an array."""
    import numpy as np

    try:
        point = np.array([float(v) for v in text.split(",")])
    except ValueError:
        point = np.zeros(0)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise argparse.ArgumentTypeError(f"must be three numbers x,y,z in metres in the robot's base frame, got {text!r}")
    return point


goal.__name__ = "point"


def int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be whole numbers separated by commas, got {text!r}") from None
    if not values or min(values) < 2:
        raise argparse.ArgumentTypeError(f"each must be at least 2, got {text!r}")
    return values


def names(text: str | None) -> tuple[str, ...]:
    """Comma-separated names, blanks dropped."""
    return tuple(n.strip() for n in text.split(",") if n.strip()) if text else ()


def is_scene_file(env: str) -> bool:
    from ..envs.base import is_scene_file

    return is_scene_file(env)


def is_arm(env: str) -> bool:
    """Does ``--env`` name an arm (a shipped one, or a scene file)?"""
    return env in ARM_ENVIRONMENTS or is_scene_file(env)


def add_detector_argument(parser: argparse.ArgumentParser, default: str = "independent") -> None:
    """``--detector``: the paper's where the paper is reproduced, the joint one for people's own data (`asq detect`),
    which the robustness table of benchmarks/detection.py backs: no worse anywhere, far better on skewed and
    correlated features."""
    parser.add_argument("--detector", choices=("independent", "joint"), default=default,
                        help="joint: the variances' joint density per hypothesis, over a range of rationality "
                             "(no worse than the paper's on any pool measured, far better on skewed or correlated "
                             "features); independent: the paper's (each feature's variance alone, multiplied) "
                             f"(default: {default})")


def add_run_arguments(parser: argparse.ArgumentParser, detector: bool = True) -> None:
    """``--jobs``, ``--executor``, ``--ray-address``, ``--quiet`` (and ``--detector``): how a long run runs."""
    if detector:
        add_detector_argument(parser)
    parser.add_argument("--jobs", type=int_at_least(1), default=None,
                        help="worker processes (default: one per core); results do not depend on it")
    parser.add_argument("--executor", choices=("local", "ray"), default="local",
                        help="local process pool (default) or ray (pip install 'asqrl[ray]')")
    parser.add_argument("--ray-address", metavar="ADDRESS",
                        help="with --executor ray: the existing Ray cluster to run on (default: $RAY_ADDRESS; "
                             "none: a private local instance)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_precision_argument(parser: argparse.ArgumentParser, default: str = "float64") -> None:
    """``--precision``: the IRL engine's floating type, float64 (exact) or float32 (faster). The command line's
    default is float32: a full-scale `asq reproduce` wrote the same results.csv bytes with either
    (docs/reproduce.md#speed), and float32 moved no participant's improvement in three simulated 12-person
    studies (docs/analysis.md#speed); the library's functions keep float64."""
    parser.add_argument("--precision", choices=("float64", "float32"), default=default,
                        help="the IRL engine's floating type: float64 (exact) or float32 (faster; normalised rewards "
                             "may move slightly, and did not in a full-scale reproduction or in simulated studies) "
                             f"(default: {default})")


def add_samples_argument(parser: argparse.ArgumentParser) -> None:
    """``--samples``: the experiments' importance-sampling set for log Z, all of the training split unless
    given."""
    parser.add_argument("--samples", type=int_at_least(1), metavar="N",
                        help="the importance-sampling set for log Z: a fixed random N of the training split "
                             "instead of all of it (30,000 for Jaco); faster (about 2.7x at 10,000), but it moves "
                             "the results (docs/reproduce.md#speed); `asq study analyze --samples` is the same set, "
                             "drawn afresh each repeat (default: all)")


def run_resources(args: argparse.Namespace) -> tuple[int, str | None]:
    """--jobs and the Ray cluster's address, checked together; a note when --jobs cannot apply."""
    from ..experiments.executors import ray_address

    if args.ray_address and args.executor != "ray":
        raise AsqError("--ray-address needs --executor ray")
    address = ray_address(args.ray_address) if args.executor == "ray" else None
    if address and args.jobs is not None:
        print(f"asq: note: --jobs is ignored on the Ray cluster at {address} (its CPUs decide)", file=sys.stderr)
    return args.jobs or os.cpu_count() or 1, address


def add_llm_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("language model (OpenAI-compatible chat completions)")
    group.add_argument("--base-url", help="endpoint, e.g. http://localhost:11434/v1 (default: $OPENAI_BASE_URL "
                                          "or OpenAI)")
    group.add_argument("--model", help="model name (default: $ASQ_LLM_MODEL)")
    group.add_argument("--api-key", help="API key (default: $OPENAI_API_KEY; local servers need none)")
    group.add_argument("--samples", type=int_at_least(1), default=1,
                       help="answers per feature; majority vote (default: 1)")
    group.add_argument("--timeout", type=positive_float, default=120.0, help="seconds per request (default: 120)")
    group.add_argument("--reasoning-effort", help="e.g. high (sent only when given)")
    group.add_argument("--no-json-mode", action="store_true", help="do not ask the server for a JSON response format")


def llm_options(args: argparse.Namespace) -> dict:
    """The language model's settings from :func:`add_llm_arguments`'s arguments."""
    return {"base_url": args.base_url, "model": args.model, "api_key": args.api_key, "samples": args.samples,
            "timeout": args.timeout, "json_mode": not args.no_json_mode, "reasoning_effort": args.reasoning_effort}


def add_env_argument(parser: argparse.ArgumentParser, default: str, help: str) -> None:
    """``--env NAME``; the old positional spelling (``asq experiment grid``) still works, with a note."""
    parser.add_argument("--env", default=None, help=f"{help} (default: {default})")
    parser.add_argument("env_positional", nargs="?", metavar="ENV", help=argparse.SUPPRESS)
    parser.set_defaults(env_default=default)


def add_features_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--features", type=int, choices=(4, 8), help=argparse.SUPPRESS)  # deprecated: --env jaco8
