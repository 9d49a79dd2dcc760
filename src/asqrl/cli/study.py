"""``asq study init|serve|export|backup|simulate`` (and, from :mod:`.study_analysis`, ``analyze`` and ``power``): the
user study's protocol, server, data and simulated participants."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..errors import AsqError
from . import study_analysis
from .arguments import int_at_least

MIN_ADMIN_TOKEN = 16  # characters: `serve` refuses a shorter admin token (the library and its tests take any)
MIN_ADMIN_DISTINCT = 8  # different characters in it: `aaaa…` or a row of spaces is long but guessed at once


def _count(n: int, word: str) -> str:
    """``n`` and ``word``, plural but for one: "1 task", "3 tasks"."""
    return f"{n} {word}" + ("" if n == 1 else "s")


def cmd_study_init(args: argparse.Namespace) -> int:
    from ..files import atomic_write
    from ..study.protocol import ALL_ORDERS_UP_TO, default_protocol, load_protocol, session_steps

    out = Path(args.out)
    if out.exists() and not args.force:
        raise AsqError(f"{out} exists; give --force to replace it")
    conditions = None if args.conditions is None else [c for c in args.conditions.split(",") if c.strip()]
    text = default_protocol(args.recruitment, conditions)
    atomic_write(out, lambda f: f.write(text))
    protocol = load_protocol(out)
    steps = session_steps(protocol, protocol.order_for(0))
    design = "every order" if len(protocol.conditions) <= ALL_ORDERS_UP_TO else "a Williams design"
    print(f"Wrote {out}: {_count(len(protocol.conditions), 'condition')} ({', '.join(protocol.condition_names)}), "
          f"{_count(len(protocol.tasks), 'task')}, {_count(protocol.demonstrations_per_task, 'demonstration')} each, "
          f"{_count(len(protocol.orders()), 'counterbalanced order')} ({design}), "
          f"{_count(len(steps), 'step')} per participant"
          + (" (fewer after a no to the robot's question)" if any(c.ask for c in protocol.conditions) else ""))
    if protocol.placeholders:
        print("[study] information: replace the placeholder with what participants read before they consent "
              "(the experimenter's page warns until then)")
    r = protocol.recruitment
    if r is not None:
        query = "&".join(f"{n}=…" for n in (r.id_parameter, r.study_parameter, r.session_parameter) if n)
        print(f"[recruitment] {r.platform}: joining open at /join?{query}; replace the placeholder codes "
              f"({', '.join(r.placeholders)}) with yours")
    return 0


def cmd_study_serve(args: argparse.Namespace) -> int:
    import ipaddress
    import signal
    import time

    from ..envs.base import get_environment
    from ..study.protocol import load_protocol
    from ..study.server import create_app, proxy_prefix, serve, trusted_proxies
    from ..study.store import Store, new_token

    root_path = proxy_prefix(args.root_path) if args.root_path is not None else ""
    token = args.admin_token or os.environ.get("ASQ_STUDY_ADMIN_TOKEN")
    if token and len(token) < MIN_ADMIN_TOKEN:  # anyone who reaches the server may guess at it
        raise AsqError(f"the admin token (--admin-token or $ASQ_STUDY_ADMIN_TOKEN) has {len(token)} characters, "
                       f"fewer than {MIN_ADMIN_TOKEN}; give a longer one, or none for a random one")
    if token and not all("!" <= char <= "~" for char in token):  # HTTP strips a header's blanks, and sends ASCII
        raise AsqError("the admin token (--admin-token or $ASQ_STUDY_ADMIN_TOKEN) has a space or a character "
                       "outside printable ASCII, which a browser cannot send in a header as it is; give one of "
                       "letters, digits and punctuation, or none for a random one")
    if token and len(set(token)) < MIN_ADMIN_DISTINCT:
        raise AsqError(f"the admin token (--admin-token or $ASQ_STUDY_ADMIN_TOKEN) has only {len(set(token))} "
                       f"different characters, fewer than {MIN_ADMIN_DISTINCT}: it is guessed at once; give a random "
                       "one, or none for a random one")
    forwarded = trusted_proxies(args.forwarded_allow_ips) if args.forwarded_allow_ips is not None else ""
    try:
        loopback = args.host == "localhost" or ipaddress.ip_address(args.host).is_loopback
    except ValueError:  # a host name: not this machine only
        loopback = False
    if not loopback and args.root_path is None and args.forwarded_allow_ips is None:
        print(f"asq: warning: serving on {args.host} without a proxy's settings (--root-path, --forwarded-allow-ips): "
              f"the traffic, participants' tokens included, is unencrypted; put an HTTPS proxy in front "
              f"(docs/deploy/)", file=sys.stderr, flush=True)
    began = time.monotonic()

    def say(stage: str) -> None:  # start-up progress: a cold first start spends a minute or more before listening
        print(f"[{time.monotonic() - began:5.1f} s] {stage}…", flush=True)

    protocol = load_protocol(args.study)
    say(f"starting {protocol.title!r}: the environment {protocol.environment!r}")
    env = get_environment(protocol.environment, **({"pairs": args.pairs} if args.pairs else {}))
    if env.arm is None:
        raise AsqError(f"the study's environment {protocol.environment!r} has no arm to demonstrate with")
    generated = not token
    if generated:
        token = new_token()  # no O/0 or l/1 to misread where it is typed from the terminal
        print(f"admin token (give it to the experimenter's page): {token}", flush=True)
    try:
        import uvicorn  # noqa: F401
    except ImportError:
        raise AsqError("the study server needs FastAPI and uvicorn: pip install 'asqrl[study]'") from None
    view, bag_folder, abandon = None, None, None
    if protocol.arm == "simulated":
        from ..study.arm import ArmView
        from ..study.arm.workers import ArmWorkers, default_workers

        workers = default_workers() if args.arm_workers is None else args.arm_workers
        if workers:
            say(f"the 3D arm: {workers} worker process{'es' if workers > 1 else ''}")
            view = ArmWorkers(env.arm, workers)
            abandon = view.kill  # past the exit deadline: no worker outlives the server
        else:
            say("the 3D arm's start pose")
            view = ArmView(env.arm)
    else:
        bag_folder = Path(args.study).parent / protocol.bag_folder
    store = Store(args.db)
    app = create_app(protocol, store, env.arm, token, Path(args.study).read_text(encoding="utf-8"), env, view, bag_folder)
    app.state.study.prepare(say)  # the rollouts are learned before anyone can connect
    url = f"http://{args.host}:{args.port}"
    admin = f"/admin#token={token}" if generated else "/admin"  # the page reads its token from the fragment
    if root_path:
        print(f"serving {protocol.title!r} on {url} for a proxy that forwards {root_path}/ here, the prefix "
              f"stripped (database {args.db}); the experimenter's page: {root_path}{admin} on the proxy", flush=True)
    else:
        print(f"serving {protocol.title!r} on {url} (database {args.db}); the experimenter's page: {url}{admin}",
              flush=True)
    if forwarded:
        print(f"X-Forwarded-Proto, -For and -Prefix are trusted from {forwarded} only", flush=True)
    if bag_folder is not None:
        print(f"a real arm's bags dropped into {bag_folder}/participant-N/ are participant N's demonstrations",
              flush=True)

    signalled = []

    def stopped(signum, frame):  # uvicorn shuts down gracefully, then raises the signal again: end through `finally`
        signalled.append(signum)
        raise SystemExit(0)

    previous = signal.signal(signal.SIGTERM, stopped)
    try:  # from the signal, all of this has EXIT_DEADLINE seconds; past them the process ends itself (serve)
        serve(app, args.host, args.port, root_path, forwarded, abandon=abandon)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if view is not None:
            view.close()
        store.close()  # the last connection to close folds the WAL back into the database file
        if signalled:  # ended here, within the deadline: Python's own teardown took another second under load
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)
    return 0


def cmd_study_export(args: argparse.Namespace) -> int:
    from ..study.export import export
    from ..study.store import Store

    if not Path(args.db).is_file():
        raise AsqError(f"study database {args.db!r} does not exist")
    store = Store(args.db)
    try:
        counts = export(store, args.out)
    finally:
        store.close()
    print(f"Wrote {', '.join(f'{k}.csv ({v} rows)' for k, v in counts.items())} to {args.out}")
    return 0


def cmd_study_backup(args: argparse.Namespace) -> int:
    from ..study.store import backup

    counts = backup(args.db, args.out, args.force)
    print(f"Backed up {args.db} to {args.out} (integrity check ok): participants {counts['participants']}, "
          f"answers {counts['answers']}, schema version {counts['schema_version']}")
    return 0


def cmd_study_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from ..study.simulate import simulate

    result = simulate(args.url, args.admin_token or os.environ.get("ASQ_STUDY_ADMIN_TOKEN", ""), args.participants,
                      args.seed, args.pairs, concurrent=args.concurrency, arm=args.arm, think=args.think,
                      drag=args.drag)
    lat = np.array(result["latencies"]) * 1e3
    print(f"{result['participants']} participants ({result['took_part_now']} took part now) in "
          f"{result['seconds']:.1f} s; {len(lat)} requests, median {np.median(lat):.1f} ms, "
          f"99th percentile {np.percentile(lat, 99):.1f} ms")
    if result["scene_s"]:
        scene = np.array(result["scene_s"])
        print(f"3D views: {len(scene)} opened, first scene frame after median {np.median(scene) * 1e3:.0f} ms, "
              f"at most {scene.max() * 1e3:.0f} ms")
    if args.drag:
        print(f"dragged takes: {result['drag_updates']} gizmo updates sent at 30 Hz")
    return 0


def add_study(sub) -> None:
    study = sub.add_parser("study",
                           help="the user study: protocol, server, simulated participants, export, backup, "
                                "analysis, power",
                           description="The paper's within-subjects user study as software.")
    study_sub = study.add_subparsers(dest="action", required=True, metavar="ACTION")
    init = study_sub.add_parser("init", help="write the paper's protocol as a study file",
                                description="Write the paper's study protocol (conditions, their introductions and "
                                            "prompts word for word, objectives, tasks, targets, environment) as a "
                                            "TOML file to edit.")
    init.add_argument("--out", required=True, help="the study file to write, e.g. study.toml")
    init.add_argument("--force", action="store_true", help="replace an existing file")
    init.add_argument("--recruitment", choices=["prolific"],
                      help="also write a [recruitment] section: participants join online through an entry link "
                           "(Prolific's parameters), joining open, placeholder completion codes to replace")
    init.add_argument("--conditions", metavar="NAMES",
                      help="the conditions, comma-separated, in this order, at least two, of unguided, rollout, "
                           "explanation (the paper's three, the default), visual (the 3D view shows the explanation) "
                           "and askfirst (a yes/no question before each task)")
    init.set_defaults(func=cmd_study_init)
    serve = study_sub.add_parser("serve", help="run the study server (participant and experimenter pages)",
                                 description="Serve the study (JSON API under /api/) from a study file, keeping "
                                             "every record in an SQLite database.")
    serve.add_argument("--study", required=True, help="the study file (from `asq study init`)")
    serve.add_argument("--db", required=True, help="the SQLite database (created if missing)")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine)")
    serve.add_argument("--port", type=int_at_least(1), default=8000, help="port (default: 8000)")
    serve.add_argument("--admin-token", help="the experimenter's token, at least 16 characters (default: "
                                             "$ASQ_STUDY_ADMIN_TOKEN, else a random one, printed with the "
                                             "experimenter's page's URL)")
    serve.add_argument("--pairs", type=int_at_least(1),
                       help="start-goal pairs of the environment's pool, for the Rollout condition (default: 5000)")
    serve.add_argument("--root-path", metavar="PREFIX",
                       help="behind a reverse proxy at a path prefix, e.g. /asq for https://lab.example.org/asq/ "
                            "(the proxy strips it before forwarding; docs/deploy/nginx.conf)")
    serve.add_argument("--forwarded-allow-ips", metavar="IPS",
                       help="the reverse proxy's addresses (comma-separated; networks as 10.0.0.0/8), whose "
                            "X-Forwarded-Proto, -For and -Prefix headers are trusted (default: nobody's; a proxy on "
                            "this machine: 127.0.0.1)")
    serve.add_argument("--arm-workers", type=int_at_least(0), metavar="N",
                       help="processes that host the 3D arm, each for a share of the participants (default: one a "
                            "core, at most 4; 0: in the server's own process; docs/crowd.md)")
    serve.set_defaults(func=cmd_study_serve)
    export = study_sub.add_parser("export", help="the study's data as tidy CSVs",
                                  description="Write participants.csv, demonstrations.csv (and trajectories/), "
                                              "tlx.csv, emphasis.csv and events.csv, the study file (study.toml) "
                                              "and the robot's rewards as the server held them (served.json).")
    export.add_argument("--db", required=True, help="the study database")
    export.add_argument("--out", required=True, help="folder to write into")
    export.set_defaults(func=cmd_study_export)
    backup = study_sub.add_parser("backup", help="copy the study database safely, while the study runs",
                                  description="Copy the study database with SQLite's online backup (one consistent "
                                              "snapshot; the server goes on writing), check the copy (PRAGMA "
                                              "integrity_check) and say what it holds. The copy is written beside "
                                              "--out and renamed into place when complete.")
    backup.add_argument("--db", required=True, help="the study database")
    backup.add_argument("--out", required=True, help="the backup file to write, e.g. study-backup.sqlite")
    backup.add_argument("--force", action="store_true", help="replace --out if it exists")
    backup.set_defaults(func=cmd_study_backup)
    sim = study_sub.add_parser("simulate", help="simulated participants through the study server's API",
                               description="Take simulated participants through a running study server, over its "
                                           "HTTP API; running it again resumes.")
    sim.add_argument("--url", required=True, help="the server, e.g. http://127.0.0.1:8000")
    sim.add_argument("--admin-token", help="the experimenter's token (default: $ASQ_STUDY_ADMIN_TOKEN)")
    sim.add_argument("--participants", type=int_at_least(1), required=True, help="how many people in all")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    sim.add_argument("--pairs", type=int_at_least(1), help="start-goal pairs of the environment's pool")
    sim.add_argument("--concurrency", type=int_at_least(1), default=12,
                     help="how many take part at once, each in a thread (default: 12)")
    sim.add_argument("--think", type=float, default=0.0,
                     help="seconds each spends on a screen on average, as a person would, and a demonstration lasts "
                          "its own length (default: 0, as fast as the server answers)")
    sim.add_argument("--arm", action="store_true",
                     help="each also opens the 3D view, as a browser tab would, while taking part")
    sim.add_argument("--drag", action="store_true",
                     help="with --arm: each demonstration is a take, the cup dragged at 30 Hz along its path in the "
                          "3D view as people do (default: raw samples sent with the admin token)")
    sim.set_defaults(func=cmd_study_simulate)
    study_analysis.add_analyze(study_sub)
    study_analysis.add_power(study_sub)


COMMANDS = {"study": add_study}
