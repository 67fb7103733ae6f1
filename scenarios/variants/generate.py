#!/usr/bin/env python3
"""Writes the generated variants of `bgbg bench variants` (issue #11).

Written from docs/scenarios.md, not tuned to the planner: the layouts, the
hands' bands and the randomisation are chosen for what they test, and the
files are never edited to make a run pass. Run from the repository root:

    python3 scenarios/variants/generate.py

The hand-written variants (square-rot30-shift, square-rot90,
square-three-hands, two-squares) are not touched. Every goal of a generated
variant rests on the table or on other goals, so they stay valid with
`sim.gravity` on.
"""

import math
import os

HERE = os.path.dirname(os.path.abspath(__file__))

BEAM_LONG = [0.66, 0.042, 0.042]
BEAM_SHORT = [0.50, 0.042, 0.042]
PIN = [0.042, 0.042, 0.042]
# On the table a 0.042 m part has its centre at 0.021; a pin on a beam's end
# at 0.063.
ON_TABLE = 0.021
ON_BEAM = 0.063

HEADER = """# A generated variant for `bgbg bench variants` (issue #11), written by
# scenarios/variants/generate.py from docs/scenarios.md, not tuned to the planner.
# Poses are [x, y, z, yaw_deg]; lengths in metres. Do not edit: change the script.
"""

PLANNER = """[planner]
step_size = 0.2
contact_threshold = 1e-4
goal_threshold = 1e-4
pregrasp_height = 0.16
pregrasp_switch = 0.01
"""


def square(cx, cy, suffix="", rot_deg=0.0):
    """The paper's square (two long beams, two short ones, a pin on each
    corner) centred at (cx, cy), resting on the table, rotated by rot_deg."""
    half_w, half_h = 0.316, 0.277
    local = [
        ("beam1", "beam", BEAM_LONG, (0.0, -half_h, ON_TABLE, 0.0)),
        ("pinA", "pin", PIN, (half_w, -half_h, ON_BEAM, 0.0)),
        ("beam2", "beam", BEAM_SHORT, (half_w, 0.0, ON_TABLE, 90.0)),
        ("pinB", "pin", PIN, (half_w, half_h, ON_BEAM, 0.0)),
        ("beam3", "beam", BEAM_LONG, (0.0, half_h, ON_TABLE, 0.0)),
        ("pinC", "pin", PIN, (-half_w, half_h, ON_BEAM, 0.0)),
        ("beam4", "beam", BEAM_SHORT, (-half_w, 0.0, ON_TABLE, 90.0)),
        ("pinD", "pin", PIN, (-half_w, -half_h, ON_BEAM, 0.0)),
    ]
    r = math.radians(rot_deg)
    out = []
    for name, kind, size, (x, y, z, yaw) in local:
        gx = cx + x * math.cos(r) - y * math.sin(r)
        gy = cy + x * math.sin(r) + y * math.cos(r)
        out.append((name + suffix, kind, size, (gx, gy, z, yaw + rot_deg)))
    return out


def arm(name, home, lo, hi, reach_lo, reach_hi, comment=None):
    text = ""
    if comment:
        text += "".join(f"# {line}\n" for line in comment.splitlines())
    text += f"""[[arm]]
name = "{name}"
home = {fmt(home)}
[arm.workspace]
min = {fmt(lo)}
max = {fmt(hi)}
[arm.reachable]
min = {fmt(reach_lo)}
max = {fmt(reach_hi)}

"""
    return text


def num(v):
    """A TOML float: four decimals at most, always with a decimal point."""
    text = f"{v:.4f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def fmt(values):
    return "[" + ", ".join(num(v) for v in values) + "]"


def component(name, kind, size, goal):
    return f"""[[component]]
name = "{name}"
kind = "{kind}"
size = {fmt(size)}
goal = {fmt(goal)}

"""


def write(name, description, steps, offset, parts, arms):
    text = HEADER + f"""
[scenario]
name = "{name}"
description = "{description}"
steps = {steps}

{PLANNER}
[randomise]
offset_x = {offset[0]}
offset_y = {offset[1]}
yaw_deg = 180.0

"""
    text += "".join(component(*p) for p in parts)
    text += "".join(arms)
    with open(os.path.join(HERE, name + ".toml"), "w", encoding="utf-8") as f:
        f.write(text.rstrip() + "\n")


def main():
    # The square with four hands, one per quadrant, bands overlapping 0.3 m
    # around the square's centre lines.
    table_lo, table_hi = (-1.6, -1.2, 0.0), (1.6, 1.8, 0.6)
    cx, cy = 0.0, 0.277
    quadrants = [
        ("south-west", (-0.6, -0.2, 0.3, 0.0), (-1.6, -1.2, 0.0), (cx + 0.15, cy + 0.15, 0.6)),
        ("south-east", (0.6, -0.2, 0.3, 0.0), (cx - 0.15, -1.2, 0.0), (1.6, cy + 0.15, 0.6)),
        ("north-west", (-0.6, 0.75, 0.3, 0.0), (-1.6, cy - 0.15, 0.0), (cx + 0.15, 1.8, 0.6)),
        ("north-east", (0.6, 0.75, 0.3, 0.0), (cx - 0.15, cy - 0.15, 0.0), (1.6, 1.8, 0.6)),
    ]
    write(
        "square-four-hands",
        "The square on the table, four hands, one per quadrant",
        600,
        (1.0, 1.0),
        square(cx, cy),
        [arm(n, h, lo, hi, table_lo, table_hi) for n, h, lo, hi in quadrants],
    )

    # Four squares in a 2x2 grid (32 parts), four hands, one per quadrant.
    big_lo, big_hi = (-1.9, -1.2, 0.0), (1.9, 2.0, 0.6)
    gx, gy = 0.8, 0.4
    parts = []
    for sx, sy, tag in [(-gx, -gy + 0.3, "SW"), (gx, -gy + 0.3, "SE"), (-gx, gy + 0.7, "NW"), (gx, gy + 0.7, "NE")]:
        parts += square(sx, sy, tag)
    mid_y = 0.5
    quadrants = [
        ("south-west", (-0.8, -0.5, 0.3, 0.0), (-1.9, -1.2, 0.0), (0.15, mid_y + 0.15, 0.6)),
        ("south-east", (0.8, -0.5, 0.3, 0.0), (-0.15, -1.2, 0.0), (1.9, mid_y + 0.15, 0.6)),
        ("north-west", (-0.8, 1.5, 0.3, 0.0), (-1.9, mid_y - 0.15, 0.0), (0.15, 2.0, 0.6)),
        ("north-east", (0.8, 1.5, 0.3, 0.0), (-0.15, mid_y - 0.15, 0.0), (1.9, 2.0, 0.6)),
    ]
    write(
        "four-squares",
        "Four squares in a 2x2 grid (32 parts), four hands, one per quadrant",
        2400,
        (0.6, 0.6),
        parts,
        [arm(n, h, lo, hi, big_lo, big_hi) for n, h, lo, hi in quadrants],
    )

    # Crowded goals: two decks of six 0.3 m beams side by side, 5 mm apart,
    # each with a pin on its outer end; two hands meeting in the middle.
    parts = []
    pitch = 0.042 + 0.005
    for deck, x0, end in [("L", -0.3, -0.129), ("R", 0.3, 0.129)]:
        for k in range(6):
            y = (k - 2.5) * pitch
            parts.append((f"plank{deck}{k}", "beam", [0.3, 0.042, 0.042], (x0, y, ON_TABLE, 0.0)))
            parts.append((f"peg{deck}{k}", "pin", PIN, (x0 + end, y, ON_BEAM, 0.0)))
    write(
        "crowded-decks",
        "Two decks of six planks 5 mm apart, a peg on each (24 parts), two hands",
        1500,
        (0.7, 0.7),
        parts,
        [
            arm("left", (-0.6, 0.0, 0.3, 0.0), (-1.6, -1.2, 0.0), (0.15, 1.2, 0.6), (-1.6, -1.2, 0.0), (1.6, 1.2, 0.6)),
            arm("right", (0.6, 0.0, 0.3, 0.0), (-0.15, -1.2, 0.0), (1.6, 1.2, 0.6), (-1.6, -1.2, 0.0), (1.6, 1.2, 0.6)),
        ],
    )

    # A handover chain: three hands in bands along x, every goal at the east
    # end; parts start anywhere on the table, so those starting in the west
    # pass through the middle hand.
    parts = []
    for k in range(3):
        y = -0.3 + 0.3 * k
        parts.append((f"rail{k}", "beam", [0.3, 0.042, 0.042], (1.05, y, ON_TABLE, 90.0)))
        parts.append((f"stud{k}", "pin", PIN, (0.85, y, ON_TABLE, 0.0)))
    write(
        "chain-three-hands",
        "Six parts whose goals lie at the east end, three hands in bands: west parts go through the middle hand",
        900,
        (2.4, 0.3),
        parts,
        [
            arm("west", (-1.0, 0.0, 0.3, 0.0), (-1.5, -0.7, 0.0), (-0.25, 0.7, 0.6), (-1.5, -0.7, 0.0), (1.5, 0.7, 0.6)),
            arm("middle", (0.0, -0.5, 0.3, 0.0), (-0.45, -0.7, 0.0), (0.45, 0.7, 0.6), (-1.5, -0.7, 0.0), (1.5, 0.7, 0.6)),
            arm("east", (1.0, 0.0, 0.3, 0.0), (0.25, -0.7, 0.0), (1.5, 0.7, 0.6), (-1.5, -0.7, 0.0), (1.5, 0.7, 0.6)),
        ],
    )

    # The square resting on the table (pins on the beams' ends), rotated 45
    # degrees and shifted, two hands.
    write(
        "square-table-rot45",
        "The square resting on the table, rotated 45 degrees and shifted (-0.1, 0.1) m",
        600,
        (1.0, 1.0),
        square(-0.1, 0.377, rot_deg=45.0),
        [
            arm("left", (-0.6, 0.277, 0.3, 0.0), (-1.6, -1.2, 0.0), (0.15, 1.8, 0.6), table_lo, table_hi),
            arm("right", (0.6, 0.277, 0.3, 0.0), (-0.15, -1.2, 0.0), (1.6, 1.8, 0.6), table_lo, table_hi),
        ],
    )


if __name__ == "__main__":
    main()
