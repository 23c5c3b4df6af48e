"""``tempovla serve``: the command line of the policy server. Standard library only at module level, so
``tempovla --help`` stays fast; torch and websockets are loaded when the command runs."""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

INSTALL_HINT = "the policy server needs the serve and policy extras: pip install 'tempovla[serve,policy]'"


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``tempovla serve`` (shared with ``python -m tempovla.serve.cli``)."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--run", help="training run directory (its latest checkpoint is served)")
    source.add_argument(
        "--lerobot",
        metavar="PATH",
        help="a LeRobot checkpoint (pi05_tempo / smolvla_tempo, or pi05 / smolvla at 1x only), served from the "
        "plugin's Python 3.12 environment (integrations/lerobot)",
    )
    parser.add_argument("--step", type=int, default=None, help="serve this checkpoint step instead of the latest")
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="interface to bind (default %(default)s, loopback only; the protocol is not encrypted)",
    )
    parser.add_argument("--port", type=int, default=8765, help="TCP port (default %(default)s; 0 = any free port)")
    parser.add_argument(
        "--token-env",
        metavar="NAME",
        default=None,
        help="require a bearer token, read from this environment variable (never from the command line)",
    )
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    parser.add_argument("--max-batch", type=int, default=8, help="most requests served by one forward pass")
    parser.add_argument(
        "--batch-wait-ms",
        type=float,
        default=2.0,
        help="with several clients connected, wait this long to batch their requests (default %(default)s)",
    )
    parser.add_argument(
        "--max-prompt-cache",
        type=int,
        default=256,
        help="distinct prompts whose text features stay cached (default %(default)s; bounds the server's memory)",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    parser.add_argument("--quiet", action="store_true", help="log warnings only")


def run_serve(args: argparse.Namespace) -> int:
    """Load the run once and serve until interrupted (SIGINT / SIGTERM)."""
    token = None
    if args.token_env is not None:
        token = os.environ.get(args.token_env)
        if not token:
            raise ValueError(f"--token-env {args.token_env}: the environment variable is unset or empty")
    if args.max_batch < 1:
        raise ValueError(f"--max-batch must be >= 1, got {args.max_batch}")
    if args.max_prompt_cache < 0:
        raise ValueError(f"--max-prompt-cache must be >= 0, got {args.max_prompt_cache}")
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port must be in 0..65535, got {args.port}")
    try:
        import websockets  # noqa: F401
    except ImportError:
        raise ValueError(INSTALL_HINT) from None
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    # websockets logs every failed handshake with a traceback; our own one-line records say what happened.
    logging.getLogger("tempovla.serve.websockets").setLevel(logging.ERROR)
    # The event loop and the inference thread share the GIL. At Python's default 5 ms switch interval a frame that
    # arrives while the model runs waits up to 5 ms per hand-off; 0.5 ms cuts that tail (this process is ours alone).
    sys.setswitchinterval(0.0005)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)

    import asyncio

    from tempovla.serve.server import load_server

    if args.lerobot is not None:
        if args.step is not None:
            raise ValueError("--step is for --run; --lerobot PATH names one checkpoint directory")
        load = _lerobot_loader()
        source: dict = {"path": args.lerobot}
    else:
        load, source = load_server, {"run": args.run, "step": args.step}
    server = load(
        **source,
        device=args.device,
        host=args.host,
        port=args.port,
        token=token,
        max_batch=args.max_batch,
        max_prompt_cache=args.max_prompt_cache,
        batch_wait_ms=args.batch_wait_ms,
    )

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        task = asyncio.create_task(server.serve_async(stop))
        while not server._ready.is_set() and not task.done():
            await asyncio.sleep(0.01)
        if not task.done():
            # One machine-readable line on stdout (scripts and tests read the bound port from it).
            print(
                f"tempovla serve: listening on {server.url} (health: http://{server.host}:{server.port}/healthz)",
                flush=True,
            )
        await task

    asyncio.run(main())
    return 0


def _lerobot_loader():
    try:
        from lerobot_policy_tempo.serve import load_lerobot_server
    except ImportError:
        raise ValueError(
            "--lerobot needs the LeRobot plugin's environment (Python >= 3.12): python3.12 -m venv "
            "integrations/lerobot/.venv && integrations/lerobot/.venv/bin/pip install -e . -e integrations/lerobot, "
            "then run integrations/lerobot/.venv/bin/tempovla serve --lerobot PATH"
        ) from None
    return load_lerobot_server


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``serve`` to the ``tempovla`` command."""
    p = subparsers.add_parser(
        "serve",
        help="serve a trained policy over a websocket: action chunks at a per-request speed",
        description="Load a run's checkpoint (or a LeRobot checkpoint: --lerobot) once and answer action-chunk "
        "requests (observation, instruction, speed) over a websocket with msgpack frames; GET /healthz returns the "
        "model metadata. See docs/serve.md.",
    )
    add_serve_arguments(p)
    p.set_defaults(func=run_serve)


def main(argv: list[str] | None = None) -> int:
    """``python -m tempovla.serve.cli``: the same command before it is wired into ``tempovla``."""
    parser = argparse.ArgumentParser(prog="tempovla serve")
    add_serve_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run_serve(args)
    except ValueError as exc:
        print(f"tempovla serve: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
