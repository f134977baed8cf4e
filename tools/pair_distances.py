#!/usr/bin/env python3
"""Count the sphere pairs of a LAMMPS data file (atom style sphere) closer than a few distances.

Usage: python3 tools/pair_distances.py DATA [EDGE ...]

The box is periodic in x and z (the chute), not in y. Distances in the data file's units
(d = 1 for the peers' decks). Prints, for each edge r, the number of pairs closer than r and
its fraction of the largest edge's count: how much of a Verlet list (cutoff + skin) lies
within a smaller margin. Plain Python, no packages (a cell grid of side >= the largest edge).
"""
import math
import sys
from collections import defaultdict


def read(path):
    text = open(path).read()
    box = {}
    for line in text.split("Atoms")[0].splitlines():
        f = line.split()
        if len(f) == 4 and f[2] in ("xlo", "ylo", "zlo"):
            box[f[2][0]] = (float(f[0]), float(f[1]))
    body = text.split("Atoms")[1].split("\n", 2)[2].split("Velocities")[0]
    pts = []
    for line in body.strip().splitlines():
        f = line.split()
        if len(f) >= 7:
            pts.append((float(f[4]), float(f[5]), float(f[6])))
    return box, pts


def main():
    path = sys.argv[1]
    edges = sorted(float(e) for e in sys.argv[2:]) or [1.0, 1.025, 1.05, 1.075, 1.1, 1.15, 1.2]
    box, pts = read(path)
    lx = box["x"][1] - box["x"][0]
    lz = box["z"][1] - box["z"][0]
    rmax = edges[-1]
    nx, nz = max(1, int(lx / rmax)), max(1, int(lz / rmax))
    cx, cz = lx / nx, lz / nz
    grid = defaultdict(list)
    for k, (x, y, z) in enumerate(pts):
        grid[(int((x - box["x"][0]) / cx) % nx, math.floor(y / rmax), int((z - box["z"][0]) / cz) % nz)].append(k)
    count = [0] * len(edges)
    for (gx, gy, gz), ks in grid.items():
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    other = grid.get(((gx + dx) % nx, gy + dy, (gz + dz) % nz))
                    if not other:
                        continue
                    for a in ks:
                        xa, ya, za = pts[a]
                        for b in other:
                            if b <= a:
                                continue
                            xb, yb, zb = pts[b]
                            ex = xa - xb
                            ex -= lx * round(ex / lx)
                            ez = za - zb
                            ez -= lz * round(ez / lz)
                            r = math.sqrt(ex * ex + (ya - yb) ** 2 + ez * ez)
                            for i, e in enumerate(edges):
                                if r < e:
                                    count[i] += 1
    for e, c in zip(edges, count):
        print(f"r < {e}: {c} pairs ({c / max(count[-1], 1):.3f} of r < {rmax})")


if __name__ == "__main__":
    main()
