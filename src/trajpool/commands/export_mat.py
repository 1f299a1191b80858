"""``trajpool export-mat --data DATASET --out DIR [--layout deo|toolbox]`` (or ``export-mat DATASET …``):
Deo-format .mat files.

Writes TrainSet.mat, ValSet.mat and TestSet.mat of a prepared dataset, so the reference code
(Deo & Trivedi's CS-LSTM, the Pooling Toolbox) runs on exactly trajpool's samples.
"""

from __future__ import annotations

import argparse
import logging

from trajpool.cli import add_dataset_argument, dataset_argument

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    add_dataset_argument(parser, "a folder made by `trajpool prepare`")
    parser.add_argument("--out", required=True, metavar="DIR", help="folder for the three .mat files")
    parser.add_argument("--layout", choices=("deo", "toolbox"), default="deo",
                        help="deo: 47-column traj, lon 1 normal/2 braking; toolbox: v_Acc, v_Vel after "
                             "laneId (49 columns), lon 1 constant/2 slowing/3 speeding (default: deo)")
    parser.add_argument("--no-compress", action="store_true",
                        help="write uncompressed .mat files (faster, larger)")


def run(args: argparse.Namespace) -> int:
    # heavy imports when the command runs (trajpool --help stays fast)
    from trajpool.data.dataset import open_dataset
    from trajpool.data.writers import write_deo_mat

    dataset = open_dataset(dataset_argument(args))
    for path in write_deo_mat(dataset, args.out, layout=args.layout, compress=not args.no_compress):
        print(path)
    return 0
