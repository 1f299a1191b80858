"""``trajpool plot --data DATASET --vehicle V --frame F [--recording R] [--run RUN_DIR] --out FILE.png``, or
``trajpool plot --data DATASET --frame F [--recording R] --scene [--run RUN_DIR] --out FILE.png``.

One chosen sample, drawn as the report draws its scenes (``report/scene.py``): the lanes, the vehicle's
3 s of history and recorded 5 s future, its neighbours' histories and recorded futures (dotted), and
with ``--run`` the run's most probable modes with their 1σ / 2σ ellipses. The sample is the one of
vehicle V at frame F (``--recording`` where two recordings have that vehicle and frame); without
``--data`` the run's own dataset is drawn from.

With ``--scene``: the whole scene at frame F (``evaluate/scenes.py``: every test vehicle there with the
full 5 s of future, at frames t ≡ 0 mod ``--scene-stride``), drawn as the report's whole scenes
(``report/whole_scene.py``): each vehicle's history, recorded future and box at t, and with ``--run`` the
run's most likely future (K = 1) with the predicted boxes that overlap marked at their first step.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from trajpool.cli import non_negative_int, positive_int
from trajpool.errors import TrajpoolError


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", metavar="DATASET",
                        help="a folder made by `trajpool prepare` (default: the dataset --run was trained on)")
    parser.add_argument("--vehicle", type=int, metavar="V",
                        help="vehicle id, as in the raw file (required unless --scene)")
    parser.add_argument("--frame", type=int, required=True, metavar="F",
                        help="the frame t the scene is drawn at (the vehicle needs 3 s of history there)")
    parser.add_argument("--scene", action="store_true",
                        help="draw the whole scene at frame F instead: every test vehicle there (the scene metrics' "
                             "scene), with --run its most likely futures and their overlaps")
    parser.add_argument("--scene-stride", type=positive_int, default=50, metavar="K",
                        help="with --scene: scenes lie at frames t ≡ 0 mod K (50, as evaluate --scenes)")
    parser.add_argument("--recording", type=non_negative_int, metavar="R",
                        help="recording index (0, 1, … in the order prepare read them; default: the one recording "
                             "with that vehicle and frame)")
    parser.add_argument("--run", metavar="RUN_DIR",
                        help="a run folder or checkpoint whose predicted modes are drawn (default: none, the "
                             "recorded tracks only)")
    parser.add_argument("--modes", type=positive_int, default=3, metavar="N",
                        help="with --run: the most probable modes drawn (those of probability ≥ 0.05)")
    parser.add_argument("--out", required=True, metavar="FILE.png", help="the picture to write (PNG)")


def find_sample(dataset: Any, vehicle: int, frame: int, recording: int | None = None) -> int:
    """The sample index of ``vehicle`` at ``frame`` (in ``recording``), or an error saying what exists."""
    # heavy imports when the command runs (trajpool --help stays fast)
    import numpy as np

    keys = dataset.sample_keys()
    mine = keys["vehicle"] == vehicle
    if recording is not None:
        mine &= keys["recording"] == recording
    where = f"vehicle {vehicle}" + (f" of recording {recording}" if recording is not None else "")
    if not mine.any():
        raise TrajpoolError(f"{dataset.path}: no sample of {where} (a vehicle id as in the raw file)")
    hit = np.flatnonzero(mine & (keys["frame"] == frame))
    if len(hit) == 0:
        frames = keys["frame"][mine]
        raise TrajpoolError(f"{dataset.path}: {where} has no sample at frame {frame}; its samples lie at frames "
                            f"{int(frames.min())}…{int(frames.max())} (3 s of history and a future point needed)")
    if len(hit) > 1:
        recs = ", ".join(f"{int(r)} ({dataset.recordings[int(r)].name})" for r in keys["recording"][hit])
        raise TrajpoolError(f"{dataset.path}: vehicle {vehicle} at frame {frame} is in recordings {recs}; "
                            "choose one with --recording")
    return int(hit[0])


def neighbour_futures(dataset: Any, index: int, neighbourhood: str, nbr_now: Any) -> list[Any]:
    """The recorded futures (positions relative to the ego at t, to 5 s) of the sample's neighbours that
    the batch holds (``nbr_now``: their positions at t), from the dataset's rows."""
    # heavy imports when the command runs (trajpool --help stays fast)
    import numpy as np

    from trajpool.data.batch import FUT_OFFSETS

    lo, hi = (int(v[index]) for v in dataset.neighbour_range(neighbourhood))
    x, y, track = (np.asarray(dataset.tracks[c]) for c in ("x", "y", "track"))
    ego = int(dataset.samples["row"][index])
    out = []
    for row in np.asarray(dataset.neighbours["row"][lo:hi], dtype=np.int64):
        at_t = np.array([x[row] - x[ego], y[row] - y[ego]])
        if not len(nbr_now) or np.abs(nbr_now - at_t).max(axis=1).min() > 0.05:
            continue  # not one the batch holds (a narrower distance neighbourhood than prepared)
        rows = np.concatenate(([row], row + FUT_OFFSETS))
        rows = rows[(rows < len(track)) & (track[np.minimum(rows, len(track) - 1)] == track[row])]
        out.append(np.stack((x[rows] - x[ego], y[rows] - y[ego]), axis=1))
    return out


def run(args: argparse.Namespace) -> int:
    if args.scene:
        if args.vehicle is not None:
            raise TrajpoolError("--scene draws every vehicle of the frame: leave --vehicle out (or --scene, for one "
                                "vehicle's sample)")
        return run_scene(args)
    if args.vehicle is None:
        raise TrajpoolError("give the vehicle: --vehicle V (or --scene for the whole scene at the frame)")
    # heavy imports when the command runs (trajpool --help stays fast)
    import numpy as np

    from trajpool.constants import CLASS_NAMES, LAT_NAMES, LON_NAMES
    from trajpool.data.batch import BatchAssembler
    from trajpool.data.dataset import open_dataset
    from trajpool.evaluate.evaluate import predictions
    from trajpool.features import FeatureConfig
    from trajpool.io import atomic_path
    from trajpool.report.figures import new_figure
    from trajpool.report.samples import lane_markings
    from trajpool.report.scene import SceneSample, draw_scene
    from trajpool.train.run import open_run

    opened = open_run(args.run) if args.run else None
    data = args.data or (opened.data if opened is not None else None)
    if data is None:
        raise TrajpoolError("give the dataset: --data DATASET (or --run RUN_DIR, whose dataset is drawn from)")
    dataset = open_dataset(data)
    index = find_sample(dataset, args.vehicle, args.frame, args.recording)
    features = opened.features if opened is not None else FeatureConfig()
    assembler = BatchAssembler(dataset, features)
    if opened is not None:
        [(_, batch, pred)] = predictions(opened.model, assembler, np.array([index]), batch_size=1)
    else:  # no run: one stand-in mode at the ego's position, never drawn (``_recorded_only``)
        batch = assembler(np.array([index]))
        pred = None
    row = int(dataset.samples["row"][index])
    marks = lane_markings(dataset).get(int(dataset.tracks["recording"][row]))
    bounds = None if marks is None else marks - float(dataset.tracks["x"][row])
    if pred is not None:
        sample = SceneSample.from_batch(batch, pred, 0, lane_bounds=bounds)
    else:
        mask = batch.nbr_mask[0].numpy().astype(bool)
        sample = SceneSample(hist_xy=batch.hist_xy[0].numpy(), fut_xy=batch.fut_xy[0].numpy(),
                             fut_mask=batch.fut_mask[0].numpy().astype(bool), nbr_xy=batch.nbr_xy[0].numpy()[mask],
                             mean_xy=np.zeros((1, 25, 2)), cov_xy=np.zeros((1, 25, 2, 2)), probs=np.ones(1),
                             cls=int(batch.cls[0]), lat=int(batch.lat[0]), lon=int(batch.lon[0]), index=index,
                             lane_bounds=None if bounds is None else tuple(float(b) for b in bounds))
    recording = dataset.recordings[int(dataset.tracks["recording"][row])].name
    title = (f"vehicle {args.vehicle} at frame {args.frame} ({recording}, sample {index}) · class "
             f"{CLASS_NAMES[sample.cls]} · true {LAT_NAMES[sample.lat]}/{LON_NAMES[sample.lon]} · "
             + (f"{opened.model.name} ({opened.checkpoint})" if opened is not None else "recorded tracks only"))
    fig = new_figure(11, 2.9)  # one panel of the report's scene figure (report.scene.scene_figure)
    ax = fig.subplots()
    draw_scene(ax, sample, max_modes=args.modes, title=title)
    if pred is None:
        _recorded_only(ax)
    futures = neighbour_futures(dataset, index, features.neighbourhood,
                                sample.nbr_xy[:, -1] if len(sample.nbr_xy) else np.zeros((0, 2)))
    for k, fut in enumerate(futures):
        ax.plot(fut[:, 1], fut[:, 0], color="0.45", lw=1, ls=":", label="neighbour future (5 s)" if k == 0 else None)
    if futures:  # the road drawn as far as they reach too
        lo, hi = ax.get_xlim()
        ys = np.concatenate([f[:, 1] for f in futures])
        ax.set_xlim(min(lo, float(ys.min()) - 2.0), max(hi, float(ys.max()) + 2.0))
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)  # what is drawn now
    with atomic_path(args.out) as tmp:  # cropped to what is drawn: the lanes' height, not the figure's
        fig.savefig(tmp, format="png", dpi=150, bbox_inches="tight")
    print(f"wrote {args.out}: {title}", file=sys.stdout)
    return 0


def find_scene(dataset: Any, frame: int, recording: int | None = None, stride: int = 50) -> tuple[Any, int]:
    """(the test split's scenes, the position of the one at ``frame`` in ``recording``), or an error that
    names the frame and says at which frames the scenes are."""
    # heavy imports when the command runs (trajpool --help stays fast)
    import numpy as np

    from trajpool.evaluate.scenes import require_scenes, scene_groups

    groups = require_scenes(scene_groups(dataset, "test", stride))
    mine = np.ones(len(groups), bool) if recording is None else groups.recording == recording
    where = f" of recording {recording} ({dataset.recordings[recording].name})" \
        if recording is not None and 0 <= recording < len(dataset.recordings) else \
        f" of recording {recording}" if recording is not None else ""
    hit = np.flatnonzero(mine & (groups.frame == frame))
    if len(hit) == 1:
        return groups, int(hit[0])
    if len(hit) > 1:
        recs = ", ".join(f"{int(r)} ({dataset.recordings[int(r)].name})" for r in groups.recording[hit])
        raise TrajpoolError(f"{dataset.path}: frame {frame} has a scene in recordings {recs}; choose one with "
                            "--recording")
    frames = groups.frame[mine]
    shown = ", ".join(str(int(f)) for f in frames) if len(frames) <= 6 else \
        f"{', '.join(str(int(f)) for f in frames[:3])}, …, {int(frames[-1])} ({len(frames)} scenes)"
    why = (f"scenes are the frames t ≡ 0 mod {stride} where two or more test vehicles have the full 5 s of future "
           "(evaluate/scenes.py)")
    if not len(frames):
        raise TrajpoolError(f"{dataset.path}: no scene at frame {frame}{where}: {why}, and it has none")
    whose = "its scenes" if recording is not None else "the scenes"
    raise TrajpoolError(f"{dataset.path}: no scene at frame {frame}{where}: {why}; {whose} lie at frames {shown}")


def run_scene(args: argparse.Namespace) -> int:
    """``plot --scene``: the whole scene at ``--frame``, with ``--run`` its most likely futures."""
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.dataset import open_dataset
    from trajpool.io import atomic_path
    from trajpool.report.naming import display
    from trajpool.report.samples import lane_markings
    from trajpool.report.scene_picks import Drawer, scene_of
    from trajpool.report.whole_scene import MODEL_COLOUR, scene_title, whole_scene_figure
    from trajpool.train.run import open_run

    opened = open_run(args.run) if args.run else None
    data = args.data or (opened.data if opened is not None else None)
    if data is None:
        raise TrajpoolError("give the dataset: --data DATASET (or --run RUN_DIR, whose dataset is drawn from)")
    dataset = open_dataset(data)
    groups, g = find_scene(dataset, args.frame, args.recording, args.scene_stride)
    drawer = None if opened is None else Drawer(display(opened.model.name), MODEL_COLOUR, opened.model,
                                                opened.features)
    scene = scene_of(dataset, groups, g, drawer, "test", lane_markings(dataset))
    title = scene_title([scene]) + (f" · {opened.checkpoint}" if opened is not None else "")
    fig = whole_scene_figure([scene], title)
    with atomic_path(args.out) as tmp:
        fig.savefig(tmp, format="png", dpi=150, bbox_inches="tight")
    print(f"wrote {args.out}: " + title.replace("\n", " · "), file=sys.stdout)
    return 0


def _recorded_only(ax: Any) -> None:
    """Take the stand-in mode back off ``ax``: ``report.scene.draw_scene`` always draws one mode (its line,
    the only one whose label gives a probability, "… p=1.00", and its ellipses, the only ellipses of a scene)."""
    # matplotlib when the command runs (trajpool --help stays fast)
    from matplotlib.patches import Ellipse

    for line in [ln for ln in ax.lines if " p=" in str(ln.get_label())]:
        line.remove()
    for patch in [p for p in ax.patches if isinstance(p, Ellipse)]:
        patch.remove()

