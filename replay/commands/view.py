"""``replay rrd`` (headless .rrd file) and ``replay view`` (native viewer, web viewer, or a
running viewer), both from an estimate MCAP.

When the MCAP holds no /estimate/* topics yet, the estimator runs first (``replay estimate``
with its defaults from spacecraft.toml) and the command says so.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote, urlsplit

import typer
from rich.console import Console

from replay.atomic import check_output
from replay.commands.samples import DEFAULT_DIR as SAMPLES_DIR
from replay.console import UserError
from replay.formats.spacecraft_toml import spacecraft_from_toml
from replay.mcapfile.flight import Flight
from replay.mcapfile.reader import read_flight
from replay.viz.blueprint import default_blueprint
from replay.viz.rerunlog import log_scene, new_recording, write_rrd
from replay.viz.scene import (
    ReplayScene,
    has_estimate,
    read_truth,
    scene_from_flight,
)

console = Console(stderr=True)


def estimate_into(mcap: Path, folder: Path) -> Path:
    """Run ``replay estimate`` (defaults from spacecraft.toml) on a converted flight MCAP,
    writing ``folder/estimate.mcap``."""
    from estimator.estimation.pipeline import Options  # the estimator stack loads only when needed
    from replay.commands.estimate import run_estimate

    output = folder / "estimate.mcap"
    run_estimate(mcap, output, Options(), force=True, progress=console.is_terminal)
    return output


def find_truth(flight: Flight) -> Path | None:
    """The truth.csv of a simulated flight: next to the magnetometer file the MCAP was converted
    from (``replay simulate`` output or a bundled sample), if that file is still there with the
    same sha256 (MCAP provenance)."""
    provenance = flight.metadata.get("provenance", {})
    digest, name = provenance.get("mag.sha256"), provenance.get("mag.file")
    if not digest or not name:
        return None
    words = shlex.split(provenance.get("command", ""))
    dirs = [Path(words[i + 1]).parent for i, w in enumerate(words[:-1]) if w == "--mag"]
    dirs += sorted(p for p in SAMPLES_DIR.glob("*") if p.is_dir())
    for folder in dirs:
        mag, truth = folder / name, folder / "truth.csv"
        if truth.is_file() and mag.is_file():
            if hashlib.sha256(mag.read_bytes()).hexdigest() == digest:
                return truth
    return None


def load_scene(mcap: Path, truth: Path | None = None, filtered: bool = False) -> ReplayScene:
    """Read ``mcap`` (estimating first if it has no /estimate/* topics) and build the scene.

    Without ``truth``, a simulated flight's truth.csv is looked for (:func:`find_truth`).
    """
    if mcap.is_dir():
        raise typer.BadParameter(
            f"{mcap}: is a directory, expected an MCAP file", param_hint="MCAP"
        )
    if not mcap.is_file():
        raise typer.BadParameter(f"{mcap}: no such file", param_hint="MCAP")
    try:
        flight = read_flight(mcap, parse_spacecraft=spacecraft_from_toml)
        if truth is None:
            truth = find_truth(flight)
            if truth is not None:
                console.print(f"overlaying the simulated truth {truth}")
        reference = read_truth(truth) if truth else None
        if not has_estimate(flight):
            console.print(
                f"{mcap} has no /estimate/* topics: running `replay estimate` first "
                "(defaults from spacecraft.toml)"
            )
            with tempfile.TemporaryDirectory(prefix="replay-estimate-") as tmp:
                flight = read_flight(
                    estimate_into(mcap, Path(tmp)), parse_spacecraft=spacecraft_from_toml
                )
        return scene_from_flight(flight, truth=reference, smoothed=not filtered)
    except ValueError as exc:
        message = str(exc) if str(mcap) in str(exc) else f"{mcap}: {exc}"
        raise typer.BadParameter(message, param_hint="MCAP") from exc


_MCAP = typer.Argument(
    ..., help="Estimate MCAP (`replay estimate` output).", metavar="MCAP", show_default=False
)
_OUTPUT = typer.Option(..., "-o", "--output", help="The .rrd file to write.")
_TRUTH = typer.Option(
    None,
    "--truth",
    exists=True,
    dir_okay=False,
    help="truth.csv of a simulated segment, to overlay (default: found next to the "
    "converted mag.csv when its sha256 matches).",
)
_FILTERED = typer.Option(
    False, "--filtered", help="Show the forward filter (12), not the smoother (13)."
)


def rrd(
    mcap: Path = _MCAP,
    output: Path = _OUTPUT,
    truth: Path | None = _TRUTH,
    filtered: bool = _FILTERED,
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output."),
) -> None:
    """Write the Rerun recording (with its default layout) to a .rrd file, headless.

    Deterministic: the recording id comes from the content and there is no log_time timeline,
    so two runs on the same MCAP give files that `rerun rrd compare` finds equal.
    """
    check_output(output, force=force, inputs=[mcap])
    start = time.perf_counter()
    scene = load_scene(mcap, truth, filtered)
    write_rrd(scene, output, force=force)
    console.print(
        f"wrote {output} ({len(scene)} grid points, {time.perf_counter() - start:.2f} s); "
        f"open it with `rerun {output}`"
    )


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _rerun_executable() -> str:
    return str(Path(sys.executable).with_name("rerun"))


def _serve_web(scene: ReplayScene, grpc_port: int, web_port: int) -> None:
    """Serve the web viewer and the recording on 127.0.0.1 until Ctrl-C."""
    with tempfile.TemporaryDirectory(prefix="replay-view-") as tmp:
        path = write_rrd(scene, Path(tmp) / "flight.rrd")
        command = [
            _rerun_executable(),
            "--bind",
            "127.0.0.1",
            "--serve-web",
            "--port",
            str(grpc_port),
            "--web-viewer-port",
            str(web_port),
            str(path),
        ]
        proc = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
        source = quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
        typer.echo(f"http://127.0.0.1:{web_port}/?url={source}")
        console.print("serving the web viewer on 127.0.0.1 (Ctrl-C to stop)")
        previous = signal.signal(signal.SIGTERM, _interrupt)
        try:
            code = proc.wait()
        except KeyboardInterrupt:
            code = 0
        finally:
            signal.signal(signal.SIGTERM, previous)
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait()
        if code:
            error = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
            raise typer.BadParameter(f"the web viewer exited with code {code}: {error[-500:]}")


#: seconds to wait for a running viewer to accept the --connect connection
CONNECT_TIMEOUT_S = 5.0


def _check_port_free(option: str, port: int) -> None:
    """A --web port must be free on 127.0.0.1, else the printed URL would be another
    program's (a viewer started earlier)."""
    if not 0 < port < 65536:
        raise UserError("expected a TCP port 1..65535", option=option, value=port)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError as exc:
            raise UserError(
                f"port {port} is in use on 127.0.0.1 ({exc.strerror or exc}; another viewer?): "
                f"choose another with {option}",
                option=option,
                value=port,
            ) from None


def _check_viewer(url: str) -> None:
    """--connect: a ``rerun+http://HOST:PORT/proxy`` URL with a viewer listening on it."""
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname or not port:
        raise UserError(
            "expected a viewer URL such as rerun+http://127.0.0.1:9876/proxy",
            option="--connect",
            value=url,
        )
    try:
        socket.create_connection((parts.hostname, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise UserError(
            f"no viewer is listening at {parts.hostname}:{port} ({reason}); start one with "
            "`rerun` or use --web",
            option="--connect",
            value=url,
        ) from None


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def view(
    mcap: Path = _MCAP,
    web: bool = typer.Option(
        False, "--web", help="Serve the web viewer on 127.0.0.1 and print its URL."
    ),
    connect: str | None = typer.Option(
        None,
        "--connect",
        help="Stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.",
    ),
    truth: Path | None = _TRUTH,
    filtered: bool = _FILTERED,
    port: int = typer.Option(9876, "--port", help="gRPC port of the --web server."),
    web_port: int = typer.Option(9090, "--web-port", help="HTTP port of the --web viewer."),
) -> None:
    """Open the replay in the Rerun viewer: native (needs a display), --web, or --connect."""
    if web and connect:
        raise typer.BadParameter("use either --web or --connect, not both")
    if not (web or connect or _has_display()):
        raise typer.BadParameter(
            "no display found: use --web (web viewer on 127.0.0.1), --connect URL, "
            "or `replay rrd MCAP -o flight.rrd` and open the file elsewhere"
        )
    if web:
        for option, number in (("--port", port), ("--web-port", web_port)):
            _check_port_free(option, number)
    if connect:
        _check_viewer(connect)
    scene = load_scene(mcap, truth, filtered)
    if web:
        _serve_web(scene, port, web_port)
        return
    rec = new_recording(scene)
    if connect:
        rec.connect_grpc(connect, default_blueprint=default_blueprint(scene))
    else:
        os.environ["PATH"] = (
            str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", "")
        )
        rec.spawn(default_blueprint=default_blueprint(scene))
    log_scene(rec, scene)
    rec.flush()
    console.print(f"sent {len(scene)} grid points to the viewer")
    rec.disconnect()
