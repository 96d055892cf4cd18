#!/usr/bin/env python
"""Build a RIENet training pack: voxelised scans + kiss-icp's trajectory over them (the teacher).

    tools/build_train_pack.py OUT.npz NAME=SPEC[#START:STOP] [NAME=SPEC ...] [--voxel 0.3] [--no-teacher]

SPEC is a folder of scans, kitti/NN (with --data-root) or synthetic/NAME[@SEED[:LENGTH_M]].
The teacher poses contain no ground truth; ground truth, where a source has it, is stored apart
and read by validation metrics only. Never pack the evaluation sequence (the shared KITTI 01 sample).
"""

from __future__ import annotations

import argparse

from tools._common import main_guard


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("sources", nargs="+", help="NAME=SPEC[#START:STOP]")
    p.add_argument("--voxel", type=float, default=0.3, help="voxel size in metres (RIENet's input grid)")
    p.add_argument("--data-root", default=None)
    p.add_argument("--no-teacher", action="store_true", help="skip the kiss-icp trajectory")
    p.add_argument("--path-from", default=None, help="synthetic sources: drive along this KITTI poses file (a folder: NAME.txt)")
    p.add_argument("--max-frames", type=int, default=None, help="synthetic sources: at most this many frames")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args()
    from tqdm import tqdm

    from odom.trainpack import PackSource, build_pack
    from odom.trajectory import cumulative_distance
    from registration.pack import save_pack

    sources = [PackSource.parse(s, args.data_root, args.path_from, args.max_frames) for s in args.sources]
    bars: dict[str, tqdm] = {}

    def progress(name: str, i: int, n: int) -> None:
        if args.no_progress:
            return
        bar = bars.setdefault(name, tqdm(total=n, desc=name, leave=True))
        bar.update(i - bar.n)

    pack = build_pack(sources, args.voxel, teacher=not args.no_teacher, progress=progress)
    for bar in bars.values():
        bar.close()
    save_pack(args.out, pack)
    for seq in pack.sequences:
        path = "-" if seq.teacher is None else f"{cumulative_distance(seq.teacher)[-1]:.1f} m"
        print(f"{seq.name}: {len(seq)} scans, mean {sum(len(s) for s in seq.scans) / len(seq):.0f} voxels, "
              f"teacher path {path}, ground truth {'yes' if seq.gt is not None else 'no'}")
    print(f"wrote {args.out}")
    return 0


def cli() -> None:
    main_guard(main)


if __name__ == "__main__":
    cli()
