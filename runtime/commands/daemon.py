"""`vtgrasp daemon --config FILE` | `vtgrasp daemon --sim`: the robot-side service (HTTP API) until SIGTERM.

- ``--config FILE``: the YAML config (docs/deploy.md), validated at start with errors that name the field.
- ``--sim``: every device simulated, the shipped default model, held-out scenes: works out of the box once the default model
  exists (``--model`` gives another one).
- ``--sim --regime realistic``: the simulated scenes under a randomizing regime (hal.sim.regime, docs/regime.md; default
  nominal). With ``--config`` the regime is the file's ``sim.world.regime``.
- ``--sim --objects-dir DIR``: the simulated scenes draw their objects from a lab's files (docs/objects.md).
- ``--bind HOST:PORT`` (default 127.0.0.1:8080), ``--model PATH``, ``--log-dir DIR`` override the config.
- The token (required off loopback), first found of: ``--token T`` (visible to every user of the computer in ``ps``: for
  tests), ``--token-file FILE`` (not accessible to every user: chmod 600), ``$VTGRASP_TOKEN``, the config's
  ``api.token`` / ``api.token_file``. It is read and checked before anything is started.

The service (devices, model, log) runs in a worker process and the HTTP API in the main one (runtime.daemon.remote), so the
API answers while a device call holds the interpreter; ``--single-process`` keeps both in one process.
Serves until SIGTERM or SIGINT, then finishes or aborts the job in flight safely, closes the devices and the log, exits 0.
A missing or invalid model, or an invalid config, exits 2 before anything is opened.
"""

from __future__ import annotations

import argparse
import logging

from hal.errors import ConfigError
from hal.sim.regime import REGIME_NAMES  # light: numpy only, no sapien


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("daemon", help="run the robot-side grasping service (HTTP API) until SIGTERM")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", help="YAML config file (see docs/deploy.md)")
    src.add_argument("--sim", action="store_true", help="simulated devices with the shipped default model")
    p.add_argument("--bind", default=None, help="HOST:PORT to listen on (default from the config: 127.0.0.1:8080)")
    p.add_argument("--token", default=None,
                   help="bearer token clients must send (required off loopback). VISIBLE to every user in `ps`: prefer "
                        "--token-file or $VTGRASP_TOKEN")
    p.add_argument("--token-file", default=None, help="read the bearer token from this file (mode 600 or 640)")
    p.add_argument("--model", default=None, help="ONNX model to use instead of the config's")
    p.add_argument("--log-dir", default=None, help="dataset directory for the attempt log instead of the config's")
    p.add_argument("--seed", type=int, default=None, help="--sim: seed of the first scene")
    p.add_argument("--objects-dir", default=None, metavar="DIR",
                   help="--sim: scenes from this folder of URDF / OBJ / STL / GLB files, every file of it (docs/objects.md)")
    p.add_argument("--regime", default=None, choices=REGIME_NAMES,
                   help="--sim: simulation regime (docs/regime.md; default nominal)")
    p.add_argument("--single-process", action="store_true",
                   help="run the service in the API's process (debugging; by default it has a worker process of its own)")
    p.set_defaults(func=daemon)


def build_config(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The validated config: --sim or --config, with the command line's overrides merged in before validation."""
    import os

    from runtime.daemon.config import load_config, sim_config

    overrides: dict[str, dict] = {}
    if args.bind is not None:
        overrides.setdefault("api", {})["bind"] = args.bind
    token_file = getattr(args, "token_file", None)
    env_token = os.environ.get("VTGRASP_TOKEN") or None
    if args.token is not None:
        overrides.setdefault("api", {}).update(token=args.token, token_file=None)
    elif token_file is not None:
        overrides.setdefault("api", {}).update(token=None, token_file=os.path.abspath(token_file))
    elif env_token is not None:
        overrides.setdefault("api", {}).update(token=env_token, token_file=None)
    if args.model is not None:
        overrides["model"] = {"path": os.path.abspath(args.model)}
    if args.log_dir is not None:
        overrides["log"] = {"dir": os.path.abspath(args.log_dir)}
    if args.seed is not None:
        overrides["sim"] = {"seed": args.seed}
    if getattr(args, "regime", None) is not None:
        if not args.sim:
            raise ConfigError("--regime", "only applies to --sim", hint="set sim.world.regime in the config file instead")
        from runtime.daemon.config import SimConfig

        overrides.setdefault("sim", {})["world"] = {**SimConfig().world, "regime": args.regime}
    objects_dir = getattr(args, "objects_dir", None)  # callers may build the Namespace without the newer flags
    if objects_dir is not None:
        if not args.sim:
            raise ConfigError("--objects-dir", "goes with --sim", hint="in a config file, give sim.world.objects_dir (absolute)")
        # every file of the folder: the shipped model was trained on the procedural library, so none of them is a training object
        sim = overrides.setdefault("sim", {})
        sim["world"] = {**sim.get("world", {"split": "test"}), "objects_dir": os.path.abspath(objects_dir), "objects_split": "all"}
    return sim_config(overrides) if args.sim else load_config(args.config, overrides=overrides)


def daemon(args: argparse.Namespace) -> int:
    from runtime.daemon.server import serve

    cfg = build_config(args)
    token = cfg.api.resolved_token()  # a bad token file exits 2 here, before a device or the worker process starts
    logging.getLogger("runtime.daemon").setLevel(logging.INFO)
    logging.getLogger(__name__).info("vtgrasp daemon on %s (%s)", cfg.api.bind, "sim" if cfg.uses_sim else "robot")
    return serve(cfg, token=token, split=not args.single_process)
