"""Import every layout under ../shared/data/tracks (or the given folder) and print, per file, the
format, how the centre line was built (skidpad rings, the cone map or a given centre line),
closed or open, the centre-line length, the lane width range and the import time:

    .venv/bin/python experiments/track_import.py [--tracks FOLDER] [--perturb SEEDS]

With ``--perturb N`` each cone layout is also rebuilt from N SLAM-like perturbed cone maps (the
generator of tests/test_cone_map.py) and the share of the centre line within 0.3 m of the
clean one is printed (the minimum over the seeds).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from festgp.errors import FestgpError
from festgp.track import detect_format, load_track

TRACKS = Path(__file__).resolve().parents[2] / "shared/data/tracks"


def _how(track, fmt: str) -> str:
    if fmt == "tum":
        return "centre line"
    return "skidpad rings" if track.self_crossing else "cone map"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tracks", type=Path, default=TRACKS, help="folder of track files")
    ap.add_argument("--perturb", type=int, default=0, help="perturbed cone maps per layout")
    args = ap.parse_args()
    files = sorted(p for p in args.tracks.glob("**/*") if p.suffix in (".yaml", ".csv"))
    if not files:
        print(f"no track files under {args.tracks}")
        return 1
    if args.perturb:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        import test_cone_map as gen  # lazy: the test's perturbation generator, only on request
    head = f"{'file':28s} {'format':7s} {'built from':14s} {'kind':6s} {'length m':>9s}"
    head += f" {'width m':>11s} {'time s':>7s}"
    print(head + ("  perturbed min" if args.perturb else ""))
    failed = 0
    for path in files:
        name = str(path.relative_to(args.tracks))
        fmt = detect_format(path.read_text(encoding="utf-8")) or "?"
        t0 = time.perf_counter()
        try:
            track = load_track(path)
        except FestgpError as exc:
            failed += 1
            print(f"{name:28s} {fmt:7s} FAILED: {exc}")
            continue
        dt = time.perf_counter() - t0
        width = track.width_left + track.width_right
        line = (
            f"{name:28s} {fmt:7s} {_how(track, fmt):14s} {'closed' if track.closed else 'open':6s}"
            f" {track.length:9.1f} {width.min():5.2f}-{width.max():5.2f} {dt:7.2f}"
        )
        if args.perturb and fmt != "tum":
            worst = 1.0
            for seed in range(args.perturb):
                blue, yellow, orange = gen.perturb(track, np.random.default_rng(1000 + seed))
                try:
                    r = gen.rebuild(blue, yellow, orange, track.start_pose)
                    frac = min(
                        gen.near_fraction(r.centre, track.centre, track.closed),
                        gen.near_fraction(track.centre, r.centre, track.closed),
                    )
                except FestgpError:
                    frac = 0.0
                worst = min(worst, frac)
            line += f"  {worst:6.2f}"
        print(line)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
