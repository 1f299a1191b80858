"""``trajpool predict CHECKPOINT_OR_RUN_DIR [MORE …] --tracks FILE [--at FRAME] [--vehicles IDS] --out FILE``,
or ``--follow FILE``: a growing NGSIM text file predicted frame by frame, one JSON line per frame on stdout."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from trajpool.cli import non_negative_float, positive_int
from trajpool.commands.prepare import add_location_arguments, checked_location
from trajpool.errors import InputError, TrajpoolError

POLL_S = 0.05  # how often --follow looks for new lines when there are none


def _ints(text: str, what: str) -> list[int]:
    try:
        return [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise InputError(f"--{what}", f"expected comma-separated integers, got {text!r}") from None


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", nargs="+", help="a run folder (its best.pt) or a checkpoint file; several "
                                                      "runs of one model (other seeds): their ensemble")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--tracks", help="a track file any reader understands (NGSIM text/CSV, …)")
    source.add_argument("--follow", metavar="FILE",
                        help="an NGSIM text file a recorder is still writing, frame after frame: each frame is "
                             "predicted once a line of a later frame arrives, one JSON line per frame on stdout "
                             "(the prediction file's layout with its frame; Ctrl-C stops)")
    parser.add_argument("--at", default=None,
                        help="frame(s) t to predict from, comma-separated, in the file's own frame numbers (highD: "
                             "25 Hz; with --frame trajpool: 10 Hz) (default: the last frame of each recording)")
    parser.add_argument("--vehicles", default=None, help="vehicle ids, comma-separated (default: every vehicle)")
    parser.add_argument("--format", dest="fmt", default=None, help="force the reader (default: detected)")
    add_location_arguments(parser, "us101 or i80 (lane roles), when the file name does not say")
    parser.add_argument("--out", default=None, help="output file, .json (nested) or .parquet (one row per step); "
                                                    "required with --tracks, not with --follow")
    parser.add_argument("--idle-timeout", dest="idle_timeout", type=non_negative_float, default=None, metavar="S",
                        help="with --follow: end after S seconds without new lines, predicting the last frame "
                             "(default: follow until Ctrl-C)")
    parser.add_argument("--frame", choices=("source", "trajpool"), default="source",
                        help="source: positions, covariances and frame numbers in the file's own units, axes and "
                             "frames (NGSIM: feet, Local_X/Local_Y, Frame_ID; highD: its metres, x/y and 25 Hz "
                             "frames); trajpool: metres, x lateral, y along travel, 10 Hz frames (default: source)")
    parser.add_argument("--top-k", dest="top_k", type=positive_int, default=None, metavar="K",
                        help="only the K most probable modes of each prediction (default: every mode)")
    parser.add_argument("--point-only", action="store_true",
                        help="only the point prediction: the most probable mode's mean, no covariances")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default: cpu)")
    parser.add_argument("--map", dest="lane_map", default=None, metavar="FILE",
                        help="a lane map (trajpool map) for a model with the lane context, instead of the one the "
                             "run was trained with (default: the run's lane_map.npz)")
    parser.add_argument("--bf16", action="store_true",
                        help="bfloat16 autocast: 2-3x faster on a CPU; the most probable mode within ~5 cm of "
                             "float32, unlikely modes can be off by metres (default: float32)")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help="torch threads (1 is fastest on a busy CPU; default: torch's choice)")
    parser.set_defaults(_parser=parser)


def check_grammar(args: argparse.Namespace) -> None:
    """The combinations argparse cannot say: ``--out`` with ``--tracks`` only, ``--at``, ``--out`` and other
    readers not with ``--follow``, ``--idle-timeout`` only with it. A usage error (exit 2), like argparse's."""
    def error(message: str) -> None:
        parser = getattr(args, "_parser", None)
        if parser is None:
            raise TrajpoolError(message)
        parser.error(message)

    if args.follow is None:
        if args.out is None:
            error("the following arguments are required: --out (with --tracks)")
        if args.idle_timeout is not None:
            error("argument --idle-timeout: only with --follow")
        return
    if args.out is not None:
        error("argument --out: not allowed with argument --follow (it prints one JSON line per frame on stdout: "
              "redirect it)")
    if args.at is not None:
        error("argument --at: not allowed with argument --follow (it predicts every frame as it arrives)")
    if args.fmt not in (None, "ngsim_text"):
        error(f"argument --format: --follow reads NGSIM text, not {args.fmt}")


def run(args: argparse.Namespace) -> int:
    check_grammar(args)
    # heavy imports when the command runs (trajpool --help stays fast)
    import torch

    from trajpool.predict import predict_file

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    vehicles = _ints(args.vehicles, "vehicles") if args.vehicles is not None else None
    if args.follow is not None:
        return follow(args, vehicles)
    at = _ints(args.at, "at") if args.at is not None else None
    result = predict_file(args.checkpoint, args.tracks, args.out, at=at, vehicles=vehicles, fmt=args.fmt,
                          location=checked_location(args), bf16=args.bf16, lane_map=args.lane_map, frame=args.frame,
                          top_k=args.top_k, point_only=args.point_only, device=args.device)
    skipped = f", {len(result.skipped)} asked-for pair(s) skipped (see 'skipped')" if result.skipped else ""
    print(f"wrote {len(result)} prediction(s) × {result.probs.shape[1]} mode(s) in {result.coordinates} coordinates "
          f"({result.units}) to {args.out}{skipped}", file=sys.stdout)
    return 0


class _Stop:
    """Ctrl-C (SIGINT) and SIGTERM as a request to stop between two frames: a line on stdout is never cut,
    and no traceback is printed. Outside the main thread (no handler can be installed there) a
    KeyboardInterrupt still stops the loop, between lines too."""

    def __init__(self) -> None:
        import signal
        import threading

        self.requested = False
        self._old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True

    def restore(self) -> None:
        import signal

        for sig, old in self._old.items():
            signal.signal(sig, old)


def follow(args: argparse.Namespace, vehicles: list[int] | None) -> int:
    """``--follow FILE``: tail the file, push each complete frame, print its predictions as one JSON line."""
    import json
    import logging
    import os
    import time
    from pathlib import Path

    from trajpool.data.readers.ngsim_text import recording_info
    from trajpool.predict import Predictor
    from trajpool.streaming import GrowingFile, NgsimFrames, StreamingPredictor

    log = logging.getLogger("trajpool.predict")
    path = Path(args.follow)
    predictor = Predictor.from_checkpoint(args.checkpoint, bf16=args.bf16, lane_map=args.lane_map, device=args.device)
    stream = StreamingPredictor(predictor, recording=recording_info(path, checked_location(args), "ngsim_text"),
                                inputs="trajpool", frame=args.frame, top_k=args.top_k, point_only=args.point_only,
                                vehicles=vehicles)
    tail, frames = GrowingFile(path), NgsimFrames(path)
    out = sys.stdout
    counts = {"frames": 0, "predictions": 0}

    def emit(frame: int, c: dict) -> None:
        result = stream.push(frame, c["vehicle"], c["x"], c["y"], c["speed"], c["lane"], accel=c["accel"],
                             length=c["length"], width=c["width"], vclass=c["vclass"])
        obj = result.to_json()
        shown = int(round(float(stream.source_frame.frames(frame)))) if args.frame == "source" else frame
        line = json.dumps({"schema_version": obj.pop("schema_version"), "frame": shown, **obj}, separators=(",", ":"))
        out.write(line + "\n")
        out.flush()
        counts["frames"] += 1
        counts["predictions"] += len(result)

    log.info("following %s: one JSON line per frame on stdout%s", path,
             f", ending after {args.idle_timeout:g} s without new lines" if args.idle_timeout is not None
             else " (Ctrl-C stops)")
    if not path.exists():
        log.info("%s does not exist yet: waiting for it", path)
    stop = _Stop()
    last = time.monotonic()
    try:
        while not stop.requested:
            data = tail.read()
            if data:
                last = time.monotonic()
                for frame, c in frames.feed(data):
                    emit(frame, c)
                    if stop.requested:
                        break
            elif args.idle_timeout is not None and time.monotonic() - last >= args.idle_timeout:
                for frame, c in frames.flush():  # nothing came for that long: the last frame is complete
                    emit(frame, c)
                break
            else:
                time.sleep(POLL_S)
    except KeyboardInterrupt:  # only where no signal handler could be installed
        pass
    except BrokenPipeError:  # the reader of stdout went away: nothing more to say to it
        os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
        return 0
    finally:
        stop.restore()
        tail.close()
    late = f", {frames.late} late line(s) dropped" if frames.late else ""
    log.info("%s: %d frame(s), %d prediction(s)%s%s", path.name, counts["frames"], counts["predictions"], late,
             ", stopped" if stop.requested else "")
    return 0
