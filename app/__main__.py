"""``python -m app serve``: the study app (Gradio page + Viser 3D view), fully offline.

    python -m app serve [--checkpoints checkpoints/] [--runs runs/app] [--host 127.0.0.1] [--port 7860]
                        [--viser-port PORT+1]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
from pathlib import Path
from typing import Any

# Offline: no usage analytics or version checks from gradio / huggingface_hub.
os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


def port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def create(checkpoints: str | Path = "checkpoints", runs: str | Path = "runs/app", host: str = "127.0.0.1",
           viser_port: int | None = 7861, torch_threads: int = 1) -> tuple[Any, Any]:
    """Build the page and its context (Viser started when ``viser_port`` is not None); returns (demo, ctx)."""
    import torch

    from app.catalog import Catalog
    from app.handlers import AppContext
    from app.jobs import TrainJobs
    from app.session import Session
    from app.ui import build
    from app.viewer3d import LatentViewer

    torch.set_num_threads(torch_threads)  # small batches: threads only contend (2-core machines)
    catalog = Catalog(checkpoints, runs)
    viewer = LatentViewer(host, viser_port) if viser_port is not None else None
    ctx = AppContext(catalog, Session(catalog), TrainJobs(runs, catalog), viewer)
    return build(ctx), ctx


QUEUE_SIZE = 64  # requests waiting at once, all visitors together; more are refused ("queue full")


def launch(demo: Any, ctx: Any, host: str, port: int) -> None:
    from app.ui import PAGE_CSS

    # the page uploads nothing: Gradio's upload route stays, capped to a size no real request needs
    demo.queue(default_concurrency_limit=4, max_size=QUEUE_SIZE).launch(
        server_name=host, server_port=port, prevent_thread_lock=True, quiet=True, ssr_mode=False, css=PAGE_CSS,
        allowed_paths=[str(ctx.video_dir)], footer_links=[], mcp_server=False, pwa=False, max_file_size="1kb")


def shutdown(demo: Any, ctx: Any) -> None:
    ctx.jobs.stop_all()
    if ctx.viewer is not None:
        ctx.viewer.stop()
    demo.close()


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def serve(args: argparse.Namespace) -> int:
    viser_port = args.viser_port if args.viser_port is not None else args.port + 1
    for name, port in (("--port", args.port), ("--viser-port", viser_port)):
        if not port_free(args.host, port):
            print(f"error: {name} {port} is in use on {args.host}; pick another", file=sys.stderr)
            return 2
    if viser_port == args.port:
        print("error: --viser-port must differ from --port", file=sys.stderr)
        return 2
    demo, ctx = create(args.checkpoints, args.runs, args.host, viser_port)
    launch(demo, ctx, args.host, args.port)
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops training runs and servers like Ctrl+C
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "") else args.host
    print(f"TPC study app: http://{shown}:{args.port}/  (3D view on port {viser_port}; Ctrl+C stops)", flush=True)
    try:
        demo.block_thread()
    except KeyboardInterrupt:
        pass
    finally:
        shutdown(demo, ctx)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app", description="The TPC study app.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("serve", help="Serve the study app (Gradio page with an embedded Viser 3D view).")
    p.add_argument("--checkpoints", default="checkpoints", help="Folder of *.safetensors checkpoints.")
    p.add_argument("--runs", default="runs/app", help="Where training runs started from the page go.")
    p.add_argument("--host", default="127.0.0.1", help="Interface to bind (0.0.0.0 to serve the network).")
    p.add_argument("--port", type=int, default=7860, help="Port of the page.")
    p.add_argument("--viser-port", type=int, default=None, help="Port of the 3D view (default: --port + 1).")
    args = parser.parse_args(argv)
    return serve(args)


if __name__ == "__main__":
    sys.exit(main())
