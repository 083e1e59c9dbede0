"""`cogact-serve`: serve a policy over zenoh (policy/transport/server.py) until Ctrl-C / SIGTERM, with
--stream-listen also over the stream transport (policy/transport/stream_server.py), and with --openpi-listen also
over openpi's websocket protocol (policy/transport/openpi_server.py).

    cogact-serve --checkpoint DIR         a released CogACT checkpoint directory (GPU box)
    cogact-serve --small-model FILE       the small CPU policy (policy/small_backbone.py)
    cogact-serve --scripted ROBOT         sim only: scripted chunks from the sim's object poses (sim_mocks/scripted_expert.py)
options:
    --listen ENDPOINT     zenoh endpoint to listen on (repeatable); default tcp/127.0.0.1:7447 (loopback only).
                          Listening on a network interface is always this explicit choice, and it must be mutual
                          TLS (tls/... with --tls-config setting enable_mtls: true) unless --allow-unauthenticated
                          (docs/transport.md, "Access control").
    --allow-unauthenticated  accept a network endpoint that anyone who reaches it can query (plain TCP, or TLS
                          without client certificates, or any --openpi-listen network address); refused without it
    --openpi-listen HOST:PORT  also serve openpi-client robots at ws://HOST:PORT (beside the zenoh endpoint);
                          a loopback host (127.0.0.1, localhost, [::1]) unless --allow-unauthenticated
    --stream-listen ENDPOINT  also serve over the stream transport (policy/transport/stream_server.py), the
                          fastest: stream/HOST:PORT (plain TCP) or stream-tls/HOST:PORT (TLS from --tls-config, mutual
                          with enable_mtls); the same access rule as --listen
    --connect ENDPOINT    also connect out (repeatable), e.g. to the sim process that publishes the sim state
    --key-prefix P        zenoh key prefix (default cogact): P/infer and P/meta
    --tls-config FILE     YAML with zenoh's TLS settings (keys of runtime.config.schema.TlsConfig)
    --device DEV          torch device for --checkpoint / --small-model (default cuda when available, else cpu)
    --action-frame F      camera | base | ee: the frame the model was trained in, reported in P/meta
    --cfg-scale S         --checkpoint / --small-model: classifier-free guidance scale for requests that name none
    --ddim-steps N        ... and DDIM steps (a cogact-run client sends its robot YAML's policy.cfg_scale and
                          policy.ddim_steps with every request, which the model then samples with; see
                          policy/sampler_options.py). Defaults: the model's own (1.5 and 10 for CogACT).
Exit codes: 0 after a clean stop, 2 for a bad command line or configuration (a --scripted robot YAML included), 1 when
the policy cannot be loaded.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from policy.sampler_options import sampler_options
from runtime.child_process import watch_lifeline
from runtime.endpoint_access import check_exposure, is_local_endpoint, is_mutual_tls

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="cogact-serve", description="Serve a CogACT-compatible policy over zenoh.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", metavar="DIR")
    src.add_argument("--small-model", metavar="FILE")
    src.add_argument("--scripted", metavar="ROBOT", help="robot YAML name or path of a sim profile")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--openpi-listen", default=None, metavar="HOST:PORT",
                   help="also serve openpi-client robots over openpi's websocket + msgpack protocol")
    p.add_argument("--stream-listen", default=None, metavar="ENDPOINT",
                   help="also serve over the stream transport: stream/HOST:PORT or stream-tls/HOST:PORT")
    p.add_argument("--key-prefix", default="cogact")
    p.add_argument("--tls-config", metavar="FILE")
    p.add_argument("--allow-unauthenticated", action="store_true",
                   help="serve a network endpoint without client certificates (anyone who reaches it can query)")
    p.add_argument("--device", default=None)
    p.add_argument("--tokenizer", metavar="DIR", default=None,
                   help="--checkpoint: local LLaMA-2 tokenizer folder (released CogACT checkpoints ship none)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (1 keeps latency steady when the runtime shares the CPU)")
    p.add_argument("--precision", choices=("fp32", "bf16", "auto"), default="fp32",
                   help="inference precision of the action module and the small backbone "
                        "(policy/inference_precision.py; auto: bf16 where the device computes it natively)")
    p.add_argument("--action-frame", choices=("camera", "base", "ee"), default=None)
    p.add_argument("--cfg-scale", type=float, default=None, metavar="S")
    p.add_argument("--ddim-steps", type=int, default=None, metavar="N")
    p.add_argument("--sim-state-key", default=None, help="--scripted: zenoh key of the sim state "
                                                          "(default: the robot's camera key with /state for /camera)")
    return p.parse_args(argv)


def load_tls_config(path: str) -> dict[str, Any]:
    """TLS settings for runtime.zenoh_session: file paths made absolute relative to the YAML's folder."""
    import yaml

    from runtime.config.schema import TlsConfig  # fast start: pydantic and numpy load only with --tls-config

    file = Path(path)
    if not file.is_file():
        raise ValueError(f"--tls-config: file not found: {file}")
    raw = yaml.safe_load(file.read_text()) or {}
    if not isinstance(raw, dict):
        raise ValueError(f"--tls-config {file}: expected a mapping of TLS settings")
    cfg = TlsConfig(**raw)
    out: dict[str, Any] = {}
    for key, value in cfg.model_dump().items():
        if isinstance(value, str) and value:
            p = Path(value).expanduser()
            p = p if p.is_absolute() else (file.parent / p)
            if not p.is_file():
                raise ValueError(f"--tls-config {file}: {key} file not found: {p}")
            out[key] = str(p.resolve())
        elif isinstance(value, bool):
            out[key] = value
    return out


def is_loopback_endpoint(endpoint: str) -> bool:
    """tcp/127.0.0.1:7447, tls/localhost:7447, udp/[::1]:7447 -> True; anything else False."""
    return is_local_endpoint(endpoint)


def check_listen_access(listen: list[str], tls: dict[str, Any] | None, allow_unauthenticated: bool) -> list[str]:
    """Warnings to print; raises ValueError (naming --allow-unauthenticated) for an endpoint anyone on the network
    can query when the flag is off. A local endpoint beside a mutual-TLS one is allowed, with a warning: local
    processes skip the certificate check there."""
    warnings = check_exposure(listen, tls, "the policy endpoint", allow_unauthenticated, "--allow-unauthenticated")
    if any(is_mutual_tls(ep, tls) for ep in listen):
        for ep in listen:
            if is_local_endpoint(ep) and not is_mutual_tls(ep, tls):
                warnings.append(f"{ep} beside mutual TLS: processes on this machine can query the model there "
                                f"without a client certificate")
    return warnings


def openpi_address(args: argparse.Namespace) -> tuple[str, int] | None:
    """--openpi-listen as (host, port), None without it; ValueError for a bad one or a network address that is not
    allowed (the warnings of an allowed one are printed)."""
    if args.openpi_listen is None:
        return None
    # fast start: zenoh (the policy.transport package), msgpack and websockets load only with --openpi-listen
    from policy.transport.openpi_server import check_openpi_exposure, parse_host_port

    host, port = parse_host_port(args.openpi_listen)
    for warning in check_openpi_exposure(host, port, args.allow_unauthenticated, "--allow-unauthenticated"):
        print(f"cogact-serve: warning: {warning}", file=sys.stderr)
    return host, port


def stream_listen_context(args: argparse.Namespace, tls: dict[str, Any] | None):
    """(host, port, ssl context or None) of --stream-listen, None without it; ValueError for a bad endpoint, a
    stream-tls one without --tls-config, or a network address that is not allowed (warnings printed)."""
    if args.stream_listen is None:
        return None
    # fast start: zenoh (the policy.transport package) and numpy load only with --stream-listen
    from policy.transport.stream_frames import parse_stream_endpoint
    from policy.transport.stream_tls import server_context  # the same: only with --stream-listen

    scheme, host, port = parse_stream_endpoint(args.stream_listen)
    for warning in check_exposure([args.stream_listen], tls, "--stream-listen", args.allow_unauthenticated,
                                  "--allow-unauthenticated"):
        print(f"cogact-serve: warning: {warning}", file=sys.stderr)
    if scheme == "stream-tls":
        if not tls:
            raise ValueError(f"--stream-listen {args.stream_listen} needs --tls-config (certificate and key)")
        return host, port, server_context(tls)
    return host, port, None


def load_policy(args: argparse.Namespace):  # -> Policy
    """The model for --checkpoint / --small-model."""
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    device = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if args.small_model:
        from policy.small_backbone import load_small_policy  # torch: only for --small-model

        policy = load_small_policy(args.small_model, device=device)
    else:
        from policy.vla.checkpoint import load_cogact  # the 7B model's code: only for --checkpoint

        policy = load_cogact(args.checkpoint, tokenizer_path=args.tokenizer, device=device)
    if args.precision != "fp32":
        from policy.inference_precision import apply_inference_precision  # torch: loaded only when a model is served

        print(f"cogact-serve: precision {args.precision}: {apply_inference_precision(policy, args.precision)}",
              file=sys.stderr, flush=True)
    # --cfg-scale / --ddim-steps: the defaults for requests that carry no sampler options
    for key, value in cli_sampler(args).items():
        setattr(policy, key, value)
    return policy


def cli_sampler(args: argparse.Namespace) -> dict[str, Any]:
    """--cfg-scale / --ddim-steps as sampler options (policy/sampler_options.py); ValueError names a bad one."""
    return sampler_options({k: v for k, v in (("cfg_scale", args.cfg_scale), ("ddim_steps", args.ddim_steps))
                            if v is not None})


def main(argv: list[str] | None = None) -> int:
    watch_lifeline()  # when a test or the stack started this process: die with it
    args = parse_args(argv)
    if args.scripted and (args.cfg_scale is not None or args.ddim_steps is not None):
        print("cogact-serve: --cfg-scale / --ddim-steps set a diffusion model's sampler; --scripted samples nothing",
              file=sys.stderr)
        return 2
    if args.scripted and args.precision != "fp32":
        print("cogact-serve: --precision sets a model's arithmetic; --scripted computes no model", file=sys.stderr)
        return 2
    try:
        cli_sampler(args)
    except ValueError as e:
        print(f"cogact-serve: {e}", file=sys.stderr)
        return 2
    # fast start: zenoh and numpy load once the sampler options are checked (--help and exit 2 answer first)
    from policy.transport.server import PolicyServer
    # zenoh; looked up here, where tests/policy_transport/test_openpi_server.py puts a tripwire
    from runtime.zenoh_session import open_session

    try:
        tls = load_tls_config(args.tls_config) if args.tls_config else None
    except ValueError as e:
        print(f"cogact-serve: {e}", file=sys.stderr)
        return 2
    listen = args.listen or [("tls/localhost:7447" if tls else DEFAULT_LISTEN)]
    for ep in listen:
        if ep.startswith("tls/") and not tls:
            print(f"cogact-serve: --listen {ep} needs --tls-config (certificate and key)", file=sys.stderr)
            return 2
    try:
        for warning in check_listen_access(listen, tls, args.allow_unauthenticated):
            print(f"cogact-serve: warning: {warning}", file=sys.stderr)
        openpi_at = openpi_address(args)
        stream_at = stream_listen_context(args, tls)
    except (ValueError, OSError) as e:  # OSError: a certificate or key file that cannot be read
        print(f"cogact-serve: {e}", file=sys.stderr)
        return 2
    try:
        session = open_session(listen=listen, connect=args.connect, tls=tls)
    except Exception as e:  # zenoh reports a bad endpoint or certificate here
        print(f"cogact-serve: cannot open the zenoh session on {listen}: {e}", file=sys.stderr)
        return 2
    server = openpi = stream = policy = None
    try:
        from runtime.config.load import ConfigError  # fast start: pydantic and yaml load once the server starts

        try:
            policy = load_policy_with_session(args, session)
        except ConfigError as e:  # --scripted ROBOT: a robot YAML that cannot be used is a bad configuration
            print(f"cogact-serve: {e}", file=sys.stderr)
            return 2
        except Exception as e:  # noqa: BLE001 - a clear one-line reason, then exit
            print(f"cogact-serve: cannot load the policy: {type(e).__name__}: {e}", file=sys.stderr)
            return 1
        server = PolicyServer(policy, session, prefix=args.key_prefix, action_frame=args.action_frame)
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        if openpi_at is not None:
            # only with --openpi-listen; looked up here, where tests/policy_transport/test_openpi_server.py
            # puts a tripwire
            from policy.transport.openpi_server import OpenpiServer

            try:
                openpi = OpenpiServer(server, *openpi_at)
            except OSError as e:  # the port is taken, or the host is not this machine's
                print(f"cogact-serve: cannot listen on --openpi-listen {args.openpi_listen}: {e}", file=sys.stderr)
                return 2
        if stream_at is not None:
            from policy.transport.stream_server import StreamPolicyServer  # zenoh and numpy: only with --stream-listen

            try:
                stream = StreamPolicyServer(server.serve_request, server.meta, *stream_at,
                                            model_id=server.meta()["model_id"])
            except OSError as e:
                print(f"cogact-serve: cannot listen on --stream-listen {args.stream_listen}: {e}", file=sys.stderr)
                return 2
        print(f"cogact-serve: serving {server.meta()['model_id']!r} on {args.key_prefix}/infer at "
              f"{', '.join(listen)}", flush=True)
        if openpi is not None:
            print(f"cogact-serve: serving openpi clients at {openpi.url}", flush=True)
        if stream is not None:
            print(f"cogact-serve: serving the stream transport at {args.stream_listen}", flush=True)
        stop.wait()
        return 0
    finally:
        if openpi is not None:
            openpi.close()
        if stream is not None:
            stream.close()
        if server is not None:
            server.close()
        close = getattr(policy, "close", None)
        if callable(close):
            close()
        session.close()


def load_policy_with_session(args: argparse.Namespace, session):  # -> Policy
    """The scripted source subscribes to the sim state on the server's own session."""
    if args.scripted:
        from sim_mocks.scripted_expert import scripted_policy_for_robot  # scipy.spatial, pydantic: only for --scripted

        return scripted_policy_for_robot(args.scripted, session=session, sim_state_key=args.sim_state_key)
    return load_policy(args)


if __name__ == "__main__":
    sys.exit(main())
