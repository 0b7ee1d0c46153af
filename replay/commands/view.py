"""``replay rrd`` (headless .rrd file) and ``replay view`` (native viewer, web viewer, or a
running viewer), both from an estimate MCAP; ``replay view`` also opens a .rrd file.

When the MCAP holds no /estimate/* topics yet, the estimator runs first (``replay estimate``
with its defaults from spacecraft.toml) and the command says so. A truth is overlaid only when
asked for with ``--truth FILE`` (docs/cli.md: the CSV layout).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote, urlsplit

import typer

from replay import console
from replay.console import UserError

if TYPE_CHECKING:
    import numpy.typing as npt

    from replay.viz.scene import ReplayScene

#: the first bytes of a Rerun recording file
RRD_MAGIC = b"RRF"


def estimate_into(mcap: Path, folder: Path) -> Path:
    """Run ``replay estimate`` (defaults from spacecraft.toml) on a converted flight MCAP,
    writing ``folder/estimate.mcap``."""
    from estimator.estimation.pipeline import Options  # the estimator stack loads only when needed
    from replay.commands.estimate import run_estimate

    output = folder / "estimate.mcap"
    run_estimate(mcap, output, Options(), force=True, progress=console.progress_enabled())
    return output


def _check_input(path: Path, what: str, option: str | None = None) -> None:
    """``path`` is a file, else a :class:`UserError` naming it (and ``option``, as typed)."""
    name, value = (str(path), None) if option is None else (option, str(path))
    if path.is_dir():
        raise UserError(f"is a directory, expected {what}", option=name, value=value)
    if path.exists() and not path.is_file():
        raise UserError(
            f"not a regular file (a device or a pipe), expected {what}", option=name, value=value
        )
    if not path.is_file():
        raise UserError(f"no such file, expected {what}", option=name, value=value)


_TRUTH_FILE = "a truth CSV (time,qw,qx,qy,qz[,wx,wy,wz]) or an .aem"


def load_scene(mcap: Path, truth: Path | None = None, filtered: bool = False) -> ReplayScene:
    """Read ``mcap`` (estimating first if it has no /estimate/* topics) and build the scene,
    with the truth overlay of ``truth`` (a truth CSV or a CCSDS AEM) if given, none otherwise."""
    from replay.formats.spacecraft_toml import spacecraft_from_toml
    from replay.mcapfile.reader import read_flight
    from replay.viz.scene import has_estimate, scene_from_flight

    mcap = Path(mcap)
    _check_input(mcap, "an MCAP file")
    if truth is not None:
        _check_input(Path(truth), _TRUTH_FILE, "--truth")
    try:
        reference = None
        if truth is not None:
            from replay.scoring import read_reference  # scipy's rotations: only for a truth

            reference = read_reference(truth)
    except ValueError as exc:
        raise UserError(str(exc), option="--truth") from None
    try:
        flight = read_flight(mcap, parse_spacecraft=spacecraft_from_toml)
        if not has_estimate(flight):
            console.info(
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
        raise UserError(message) from None


def is_rrd(path: Path) -> bool:
    """Whether ``path`` is a Rerun recording (by its first bytes, whatever its name)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(RRD_MAGIC)) == RRD_MAGIC
    except OSError:
        return False


_MCAP = typer.Argument(
    ..., help="Estimate MCAP (`replay estimate` output).", metavar="MCAP", show_default=False
)
_MCAP_OR_RRD = typer.Argument(
    ...,
    help="Estimate MCAP (`replay estimate` output) or a .rrd file (`replay rrd` output).",
    metavar="MCAP|RRD",
    show_default=False,
)
_OUTPUT = typer.Option(..., "-o", "--output", help="The .rrd file to write.")
_TRUTH = typer.Option(
    None,
    "--truth",
    help="Truth to overlay: a CSV time,qw,qx,qy,qz[,wx,wy,wz], other columns optional "
    "(`replay simulate` writes one), or a CCSDS AEM (.aem). No overlay without it.",
)
_FILTERED = typer.Option(
    False, "--filtered", help="Show the forward filter (12), not the smoother (13)."
)


def rrd(
    mcap: Path = _MCAP,
    output: Path = _OUTPUT,
    truth: Path | None = _TRUTH,
    filtered: bool = _FILTERED,
    force: console.Force = False,
    json_output: console.Json = False,
) -> None:
    """Write the Rerun recording (with its default layout) to a .rrd file, headless.

    Deterministic: the recording id comes from the content and there is no log_time timeline,
    so two runs on the same MCAP give files that `rerun rrd compare` finds equal.
    """
    from replay.atomic import check_output
    from replay.viz.rerunlog import write_rrd

    console.set_json(json_output)
    check_output(output, force=force, inputs=[mcap, *([truth] if truth else [])])
    start = time.perf_counter()
    scene = load_scene(mcap, truth, filtered)
    write_rrd(scene, output, force=force)
    seconds = time.perf_counter() - start
    if json_output:
        console.emit_json(
            {
                "output": str(output),
                "grid_points": len(scene),
                "start_utc": _iso(scene.t[0]),
                "end_utc": _iso(scene.t[-1]),
                "truth_overlay": scene.truth is not None,
                "state": "filtered" if filtered else "smoothed",
                "rrd_bytes": output.stat().st_size,
                "wall_time_s": round(seconds, 3),
            }
        )
    console.result(
        f"wrote {output} ({len(scene)} grid points, {seconds:.2f} s); "
        f"open it with `rerun {output}` or `replay view {output}`"
    )


def _iso(t: npt.ArrayLike) -> str:
    from estimator.astro.timescale import format_iso

    return str(format_iso(t, "ms"))


def _has_display() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _rerun_executable() -> str:
    return str(Path(sys.executable).with_name("rerun"))


def _ends_with(parent: int) -> Callable[[], None]:
    """A ``preexec_fn`` (Linux): the child gets SIGTERM when ``parent`` ends, by SIGKILL too
    (``prctl(PR_SET_PDEATHSIG)``); a parent already gone ends it at once. Otherwise the web
    viewer of a killed ``replay view --web`` kept serving, adopted by init."""

    def preexec() -> None:
        import ctypes

        ctypes.CDLL(None).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1: PR_SET_PDEATHSIG
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def _serve_web(path: Path, grpc_port: int, web_port: int) -> None:
    """Serve the web viewer and the recording ``path`` (.rrd) on 127.0.0.1 until Ctrl-C."""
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
        command,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
        preexec_fn=_ends_with(os.getpid()) if sys.platform.startswith("linux") else None,
    )
    source = quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
    typer.echo(f"http://127.0.0.1:{web_port}/?url={source}")
    console.info("serving the web viewer on 127.0.0.1 (Ctrl-C to stop)")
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
        raise UserError(f"the web viewer exited with code {code}: {error[-500:]}")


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
    default = {"rerun+http": 80, "rerun+https": 443}.get(parts.scheme)  # rerun:// names its port
    try:
        port = parts.port or default
    except ValueError:
        port = None
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname or not port:
        raise UserError(
            "expected a viewer URL such as rerun+http://127.0.0.1:9876/proxy",
            option="--connect",
            value=url,
        )
    try:
        conn = socket.create_connection((parts.hostname, port), timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
        raise UserError(
            f"no viewer is listening at {parts.hostname}:{port} ({reason}); start one with "
            "`rerun` or use --web",
            option="--connect",
            value=url,
        ) from None
    with conn:
        answer = None if parts.scheme == "rerun+https" else _http2_answer(conn)  # TLS: not probed
    if answer is not None and answer[3:4] != b"\x04":
        what = "did not answer" if not answer else "answered, but not as a gRPC server"
        raise UserError(
            f"a program listens at {parts.hostname}:{port} but {what} within "
            f"{CONNECT_TIMEOUT_S:g} s: not a Rerun viewer; start one with `rerun` or use --web",
            option="--connect",
            value=url,
        )


#: an HTTP/2 client's connection preface and an empty SETTINGS frame (RFC 9113, 3.4)
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _http2_answer(conn: socket.socket) -> bytes:
    """The first 9 bytes a server sends after the HTTP/2 preface (a gRPC server, as the
    Rerun viewer's, answers with its SETTINGS frame: type byte 0x04); empty if it says
    nothing within ``CONNECT_TIMEOUT_S`` (a silent listener would hang the stream)."""
    try:
        conn.sendall(_HTTP2_PREFACE)
        answer = b""
        while len(answer) < 9:
            part = conn.recv(9 - len(answer))
            if not part:
                break
            answer += part
    except OSError:
        return b""
    return answer


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def view(
    mcap: Path = _MCAP_OR_RRD,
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
    """Open the replay in the Rerun viewer: native (needs a display), --web, or --connect.

    MCAP may also be a .rrd file (`replay rrd` output), opened as it is."""
    if web and connect:
        raise UserError("use either --web or --connect, not both", option="--connect")
    _check_input(mcap, "an estimate MCAP or a .rrd file")  # before the display: say this first
    recording = is_rrd(mcap)
    if recording and (truth is not None or filtered):
        option = "--truth" if truth is not None else "--filtered"
        raise UserError(
            f"{mcap} is a .rrd recording, shown as it was written; give the estimate MCAP "
            f"to choose {option} (or write the .rrd with `replay rrd ... {option}`)",
            option=option,
        )
    if recording and connect:
        raise UserError(
            f"{mcap} is a .rrd recording: open it natively or with --web; --connect streams "
            "an estimate MCAP",
            option="--connect",
        )
    if web:
        for option, number in (("--port", port), ("--web-port", web_port)):
            _check_port_free(option, number)
    if connect:
        _check_viewer(connect)
    if truth is not None:
        _check_input(Path(truth), _TRUTH_FILE, "--truth")
    if not (web or connect or _has_display()):  # the options are checked first
        raise UserError(
            "no display found: use --web (web viewer on 127.0.0.1), --connect URL, "
            "or `replay rrd MCAP -o flight.rrd` and open the file elsewhere"
        )
    if recording:
        if web:
            _serve_web(mcap, port, web_port)
        else:
            _spawn_viewer(mcap)
        return
    scene = load_scene(mcap, truth, filtered)
    from replay.viz.blueprint import default_blueprint
    from replay.viz.rerunlog import log_scene, new_recording, write_rrd

    if web:
        with tempfile.TemporaryDirectory(prefix="replay-view-") as tmp:
            _serve_web(write_rrd(scene, Path(tmp) / "flight.rrd"), port, web_port)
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
    console.info(f"sent {len(scene)} grid points to the viewer")
    rec.disconnect()


def _spawn_viewer(path: Path) -> None:
    """Start the native viewer on a .rrd file (it runs on after the command returns)."""
    subprocess.Popen(
        [_rerun_executable(), str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    console.info(f"opened {path} in the Rerun viewer")
