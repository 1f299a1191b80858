"""Finding and running SUMO: network → routes → ``sumo`` with FCD and lane-change output.

SUMO is an optional dependency (``trajpool[sim]``): it is looked up lazily and, when missing, the
user gets one line saying how to install it.
"""

from __future__ import annotations

import io
import logging
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import cast

from trajpool.errors import TrajpoolError
from trajpool.progress import Progress
from trajpool.sim.demand import write_routes
from trajpool.sim.network import Network, build_network
from trajpool.sim.scenes import Scene

log = logging.getLogger(__name__)

INSTALL_HINT = "Eclipse SUMO is not installed; install it with: pip install 'trajpool[sim]'"
STEP = 0.1  # s, NGSIM's 10 Hz
LC_MODELS = ("sl2015", "lc2013")
LATERAL_RESOLUTION = 0.4  # m, switches SUMO to the sub-lane model SL2015
# s, how long an LC2013 lane change takes (SUMO's --lanechange.duration: a straight lateral ramp, 3.66 m in
# 3 s = 1.2 m/s). SUMO's own default, 0, moves the vehicle to the next lane centre within one 0.1 s step:
# a 3.66 m lateral jump that no recorded vehicle makes, which broke the heading and every constant-velocity
# estimate of the samples after it (docs/generalisation.md, "Cross-scene sets with instantaneous lane
# changes"). 0 keeps that behaviour.
LC_DURATION = 3.0


class SumoMissingError(TrajpoolError):
    """SUMO binaries cannot be found."""


@dataclass(frozen=True)
class Sumo:
    sumo: str
    netconvert: str
    version: str
    parquet: bool  # the build can write FCD as parquet (else XML, parsed in one streaming pass)


def find_sumo() -> Sumo:
    """The ``sumo`` and ``netconvert`` binaries: from the ``eclipse-sumo`` package, $SUMO_HOME or PATH."""
    homes: list[str] = []
    try:
        import sumo as sumo_pkg  # an optional dependency: the eclipse-sumo wheel (the [sim] extra)

        homes.append(sumo_pkg.SUMO_HOME)
    except ImportError:
        pass
    if os.environ.get("SUMO_HOME"):
        homes.append(os.environ["SUMO_HOME"])
    for home in homes:
        s, n = Path(home) / "bin" / "sumo", Path(home) / "bin" / "netconvert"
        if s.is_file() and n.is_file():
            return Sumo(str(s), str(n), *sumo_version(str(s)))
    s_path, n_path = shutil.which("sumo"), shutil.which("netconvert")
    if s_path and n_path:
        return Sumo(s_path, n_path, *sumo_version(s_path))
    raise SumoMissingError(INSTALL_HINT)


def sumo_version(binary: str) -> tuple[str, bool]:
    """(version, whether the build has Parquet) from ``sumo --version``."""
    out = subprocess.run([binary, "--version"], capture_output=True, text=True).stdout
    lines = out.splitlines()
    version = (lines[0] if lines else "").replace("Eclipse SUMO sumo", "").strip() or "unknown"
    features = next((ln for ln in lines if "Build features" in ln), "")
    return version, "Parquet" in features.split()


@dataclass(frozen=True)
class SumoRun:
    """The files of one SUMO run (in a work folder) and what is needed to convert them."""

    network: Network
    fcd_file: Path
    lanechange_file: Path
    warmup: float
    duration: float
    vehicles_scheduled: int
    version: str
    lc_duration: float | None = None  # s, LC2013's lane-change duration (None for SL2015)


STEP_LOG = re.compile(rb"Step #([0-9]+(?:\.[0-9]+)?)[\r\n]")


def run_with_progress(cmd: list[str], work: Path, end: float, desc: str) -> tuple[int, str]:
    """Run ``sumo`` (``cmd``, with its step log on stdout) to simulated time ``end`` (s), the step log
    driving a ``Progress`` in simulated seconds; (return code, stderr). SUMO logs every step
    (``--step-log.period 1``): its stdout is block-buffered in a pipe, so the lines arrive a buffer
    (~30 simulated s) at a time, and fewer would arrive far more rarely."""
    with tempfile.TemporaryFile() as err, Progress(end, desc, "sim s") as progress:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, cwd=work)
        stdout = cast(io.BufferedReader, proc.stdout)  # a pipe with the default buffering
        try:
            tail = b""
            while chunk := stdout.read1(65536):
                tail += chunk
                times = STEP_LOG.findall(tail)
                if times:
                    progress.advance_to(min(float(times[-1]), end))
                tail = tail[-64:]
            returncode = proc.wait()
            if returncode == 0:
                progress.advance_to(end)
            progress.close(final=returncode == 0)  # no "done" line for a failed run
        finally:
            if proc.poll() is None:  # interrupted
                proc.kill()
                proc.wait()
            stdout.close()
        err.seek(0)
        return returncode, err.read().decode(errors="replace")


def run_sumo(scene: Scene, work: Path, *, minutes: float, seed: int, demand_scale: float = 1.0,
             lc_model: str = "sl2015", warmup: float | None = None, lc_duration: float | None = None) -> SumoRun:
    """Build the network and routes in ``work`` and simulate warm-up + ``minutes`` recorded minutes.

    ``lc_duration`` (s, LC2013 only; default ``LC_DURATION``): how long a lane change takes."""
    if lc_model not in LC_MODELS:
        raise TrajpoolError(f"unknown lane-change model {lc_model!r}; valid: {', '.join(LC_MODELS)}")
    lc_duration = lane_change_duration(lc_model, lc_duration)
    if minutes <= 0:
        raise TrajpoolError(f"--minutes must be positive, got {minutes}")
    if demand_scale <= 0:
        raise TrajpoolError(f"--demand-scale must be positive, got {demand_scale}")
    binaries = find_sumo()
    warmup = scene.warmup if warmup is None else float(warmup)
    duration = round(minutes * 60.0, 1)
    end = warmup + duration
    work.mkdir(parents=True, exist_ok=True)
    network = build_network(scene, work, binaries.netconvert)
    routes_file = work / f"{scene.name}.rou.xml"
    sublane = lc_model == "sl2015"
    n = write_routes(scene, network.routes, routes_file, duration=end, seed=seed, demand_scale=demand_scale,
                     sublane=sublane)
    edges_file = work / "study_edges.txt"
    edges_file.write_text("".join(f"edge:{e}\n" for e in network.study_edges))
    fcd, lc = work / ("fcd.parquet" if binaries.parquet else "fcd.xml"), work / "lanechange.xml"
    cmd = [binaries.sumo, "--net-file", str(network.net_file), "--route-files", str(routes_file),
           "--begin", "0", "--end", f"{end:.1f}", "--step-length", f"{STEP}", "--seed", str(int(seed)),
           "--threads", "1", "--fcd-output", str(fcd),
           "--fcd-output.attributes", "x,y,speed,acceleration,lane,type",
           "--fcd-output.filter-edges.input-file", str(edges_file), "--device.fcd.begin", f"{warmup:.1f}",
           "--lanechange-output", str(lc), "--lanechange.overtake-right", "true", "--max-depart-delay", "120",
           "--time-to-teleport", "300",
           "--collision.action", "warn", "--step-log.period", "1", "--duration-log.disable", "true",
           "--no-warnings", "true"]
    if sublane:
        cmd += ["--lateral-resolution", f"{LATERAL_RESOLUTION}"]
    elif lc_duration:
        cmd += ["--lanechange.duration", f"{lc_duration:g}"]
    if not binaries.parquet:  # XML writes 2 decimals by default; keep millimetres like parquet's doubles
        cmd += ["--precision", "4"]
    log.info("sumo: %s, %.0f s warm-up + %.0f s recorded, %d vehicles scheduled, %s",
             scene.name, warmup, duration, n, lc_model)
    returncode, stderr = run_with_progress(cmd, work, end, f"simulate {scene.name}")
    if returncode != 0:
        raise TrajpoolError(f"sumo failed ({returncode}): {stderr.strip()[-2000:]}")
    return SumoRun(network, fcd, lc, warmup, duration, n, binaries.version, lc_duration)


def lane_change_duration(lc_model: str, lc_duration: float | None = None) -> float | None:
    """The lane-change duration (s) a run of ``lc_model`` uses: ``LC_DURATION`` unless given for LC2013;
    None for SL2015, whose sub-lane model moves vehicles sideways at its own lateral speeds."""
    if lc_model == "sl2015":
        if lc_duration is not None:
            raise TrajpoolError("--lc-duration is for --lc-model lc2013: the sub-lane model SL2015 sets its own "
                                "lateral speeds")
        return None
    value = LC_DURATION if lc_duration is None else float(lc_duration)
    if not (value >= 0 and value < 60):  # also refuses NaN
        raise TrajpoolError(f"--lc-duration must be in [0, 60) s, got {lc_duration}")
    return value
