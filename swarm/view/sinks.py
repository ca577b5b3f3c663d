"""Where a recording goes: an ``.rrd`` file, the web viewer served on localhost, the native
viewer.

:func:`open_recording` makes a Rerun ``RecordingStream`` (application ``bayes-swarm``, the run id
as recording id) with every sink asked for, and :class:`Viewer` keeps a served viewer up until
Ctrl-C or a timeout. Rerun is imported here and in ``swarm.view.content`` only: without the
``[view]`` extra the rest of the project never needs it.
"""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from swarm.errors import UsageError

__all__ = ["APP_ID", "Viewer", "open_recording", "require_rerun"]

APP_ID = "bayes-swarm"
WEB_PORT = 9090
GRPC_PORT = 9876


def require_rerun() -> Any:
    """Import the Rerun SDK, or say which extra installs it.

    Raises:
        UsageError: ``rerun-sdk`` is not installed.
    """
    try:
        import rerun as rr
    except ImportError:
        raise UsageError(
            "viewing needs the Rerun SDK: pip install 'bayes-swarm-zenoh[view]' (rerun-sdk)"
        ) from None
    return rr


@dataclass
class Viewer:
    """A recording's sinks and, when served, the address to open.

    Attributes:
        rec: the ``rerun.RecordingStream``.
        url: the web viewer's address (``http://127.0.0.1:PORT/?url=...``), or None.
        grpc_url: the recording's gRPC address (``rerun+http://...``): another viewer can
            connect to it (``rerun --connect URL``); None when not served.
        record: the ``.rrd`` file written, or None.
    """

    rec: Any
    url: str | None = None
    grpc_url: str | None = None
    record: Path | None = None

    def close(self) -> None:
        """Flush every sink (the file is complete after this)."""
        self.rec.flush()
        if self.record is not None and self.url is None and self.grpc_url is None:
            self.rec.disconnect()

    async def serve_for(self, seconds: float | None) -> None:
        """Keep a served viewer up for ``seconds`` (None: until Ctrl-C / cancellation)."""
        self.rec.flush()
        if self.grpc_url is None:
            return
        if seconds is None:
            await asyncio.Event().wait()
        else:
            await asyncio.sleep(seconds)

    def serve_for_sync(self, seconds: float | None) -> None:
        """:meth:`serve_for` from synchronous code; Ctrl-C stops it quietly."""
        self.rec.flush()
        if self.grpc_url is None:
            return
        with contextlib.suppress(KeyboardInterrupt):
            if seconds is None:
                while True:
                    time.sleep(3600)
            time.sleep(seconds)


def open_recording(
    run: str,
    *,
    record: Path | None = None,
    serve: bool = False,
    native: bool = False,
    web_port: int = WEB_PORT,
    grpc_port: int = GRPC_PORT,
    blueprint: Any = None,
) -> Viewer:
    """A recording with the sinks asked for.

    Args:
        run: the run id (the recording id).
        record: write an ``.rrd`` file here.
        serve: serve the recording over gRPC on 127.0.0.1 and the web viewer on ``web_port``.
        native: spawn the native viewer (the ``rerun`` program the pip wheel ships) instead of
            the web viewer.
        web_port, grpc_port: ports of the web viewer and of the gRPC server (0: any free one
            for the web viewer is not supported by Rerun; pick a free port).
        blueprint: the default layout (``swarm.view.content.blueprint``).

    Returns:
        The :class:`Viewer`.

    Raises:
        UsageError: Rerun is missing, or ``native`` without the ``rerun`` program.
    """
    rr = require_rerun()
    rec = rr.RecordingStream(APP_ID, recording_id=run)
    rr.set_log_time_enabled(False, recording=rec)  # mission_time is the one timeline
    rr.set_log_tick_enabled(False, recording=rec)
    sinks: list[Any] = []
    view = Viewer(rec)
    if record is not None:
        record = Path(record)
        record.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(record)))
        view.record = record
    server = None
    if serve and not native:
        # rerun-sdk 0.47 renamed GrpcServerSink to RelayServerSink (the old name warns, and
        # is to go); 0.46 has only the old one.
        sink_cls = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink
        server = sink_cls("127.0.0.1", grpc_port)
        sinks.append(server)
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    if server is not None:
        view.grpc_url = server.uri
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=view.grpc_url)
        view.url = f"http://127.0.0.1:{web_port}/?url={quote(view.grpc_url, safe='')}"
    if native:
        # The wheel installs `rerun` beside this interpreter, which may not be on PATH.
        beside = Path(sys.executable).with_name("rerun")
        exe = str(beside) if beside.exists() else shutil.which("rerun")
        if exe is None:
            raise UsageError(
                "--viewer native needs the 'rerun' program (shipped by the rerun-sdk wheel, "
                "on PATH in its environment); use --viewer web"
            )
        if record is not None:
            # spawn replaces the sinks: stream to the viewer and keep the file too.
            rec.spawn(connect=False, executable_path=exe)
            rec.set_sinks(rr.FileSink(str(record)), rr.GrpcSink(), default_blueprint=blueprint)
        else:
            rec.spawn(executable_path=exe, default_blueprint=blueprint)
        view.grpc_url = "native"
    if blueprint is not None:
        rec.send_blueprint(blueprint)
    return view
