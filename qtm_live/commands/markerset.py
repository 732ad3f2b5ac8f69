"""`qtm-live markerset [FILE]`: validate a marker set and print its reference geometry."""

from __future__ import annotations

import argparse

from qtm_live.markerset import load_markerset, reference_geometry


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("markerset", help="validate a marker set YAML and print its geometry")
    p.add_argument("file", nargs="?", help="marker set YAML (default: bundled swimmer21)")
    p.add_argument("--height", type=float, help="scale to this subject height in mm")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    ms = load_markerset(args.file)
    if args.height:
        ms = ms.scaled(args.height)
    geo = reference_geometry(ms)
    print(f"{ms.name}: {ms.n_markers} markers, {len(ms.segments)} segments, {len(ms.bones)} bones")
    for tri, angles in geo.triangle_angles_deg.items():
        a, b, c = tri
        print(
            f"  {a}-{b}-{c}: sides {geo.distance(a, b):.0f} {geo.distance(b, c):.0f} "
            f"{geo.distance(a, c):.0f} mm, angles {angles[0]:.1f} {angles[1]:.1f} {angles[2]:.1f} deg"
        )
    return 0
