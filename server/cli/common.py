"""What the `ppam` subcommands share: the configuration from --config/--set, the data
directory, the rig options and the command's own rig service, JSON-or-text output."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from ppam_core.config import ConfigError, ExperimentConfig, load_config, read_toml_text


def _config(args: argparse.Namespace) -> ExperimentConfig:
    if args.config is None:
        return load_config(None, args.set)
    source = f"--config {args.config}"
    return load_config(read_toml_text(args.config, source), args.set, source)


def data_dir(arg: Path | str | None) -> Path:
    """The data directory: --data, else $PPAM_DATA, else ./data."""
    return Path(arg) if arg is not None else Path(os.environ.get("PPAM_DATA", "./data"))


def _data_dir(args: argparse.Namespace) -> Path:
    return data_dir(args.data)


def _rig_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("sim", "nidaq"), default="sim", help="simulated rig or NI-DAQmx card")
    p.add_argument("--data", type=Path, default=None, help="data directory (default $PPAM_DATA or ./data)")
    p.add_argument("--channel-map", default=None, help="channel map name or TOML path (nidaq backend)")
    p.add_argument("--seed", type=int, default=0, help="simulated rig noise seed")
    truth_option(p)


def truth_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--truth", type=Path, default=None, metavar="TRUTH.toml",
                   help="sim backend: [model.*] values the simulated rig's plant uses instead of the configured "
                        "model (hidden from the controller and the API; runs record its sha256)")


def load_truth(args: argparse.Namespace):
    """The --truth file, validated like a configuration (exit 2 naming the key on a bad one)."""
    from ppam_core.truth import parse_truth

    if args.truth is None:
        return None
    if args.backend != "sim":
        raise ConfigError([f"--truth needs --backend sim (a card's plant is the real rig), got --backend {args.backend}"])
    source = f"--truth {args.truth}"
    return parse_truth(read_toml_text(args.truth, source), source)


def _service(args: argparse.Namespace):
    from server.datadir import claim_data_dir

    owner = claim_data_dir(_data_dir(args))  # first: a directory in use is refused before the rig loads
    try:
        from hardware.channel_map import DEFAULT_MAP, load_channel_map
        from hardware.factory import make_rig
        from server.control.rig_service import RigService

        rig = make_rig(args.backend, args.channel_map, args.seed, load_truth(args))
        return RigService(rig, _data_dir(args), channel_map=load_channel_map(args.channel_map or DEFAULT_MAP),
                          claim=owner).start()
    except BaseException:
        owner.release()
        raise


def _rig_errors(fn):
    """A backend that cannot start (no NI driver, no device) is a message and exit code 2."""
    def wrapped(args: argparse.Namespace) -> int:
        from hardware.nidaq_rig import NidaqError

        try:
            return fn(args)
        except NidaqError as exc:  # one line: the channel and NI's message
            print(f"ppam: {exc}", file=sys.stderr)
            return 2
    return wrapped


def _print(args: argparse.Namespace, doc: dict[str, Any], text: str) -> None:
    print(json.dumps(doc) if args.json else text)
