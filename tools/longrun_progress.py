#!/usr/bin/env python3
"""How far a long study stage has got, from its flow journal: the numbers that
examples/longruns/README.md and examples/README.md quote for runs in progress.

    python3 tools/longrun_progress.py STAGE_DIR [--window 250] [--last 8] [--fit-from 50]

STAGE_DIR is a stage of a study (`runs/study-EV2-full/graded/01-graded-dynamics`) or of a
carry (`examples/longruns/EV2-full/graded/01-graded-dynamics`): it reads `flow_state.csv`
(or `flow_state.csv.zst`, through the `zstd` command) and the species counts of
`config.toml`. Printed, per window of `--window` time units (the last `--last` windows):
mean v_x [sqrt(gd)], delta [d], y_G of A and B [d], B - A, and A and B against the mixed
reference, the number mean of all bodies' heights in the window,
    y_mix = (N_A y_G,A + N_B y_G,B) / (N_A + N_B),
so that a species is above the fully mixed state only where its y_G - y_mix > 0. Then, for
each species, the fit y_G(t) = y_f - (y_f - y_0) exp(-t / tau) over t >= --fit-from: tau by a
golden-section search of the residual, y_f and y_0 by linear least squares at each tau
(pure Python, so that it runs on a fresh machine without numpy). The fit is a description
of the journal so far, not a result: it moves while the run goes on.
"""
import argparse
import math
import pathlib
import re
import subprocess
import sys

TAU_MAX = 1e7  # the upper end of the search for tau [sqrt(d/g)]


def read_journal(stage):
    plain, packed = stage / "flow_state.csv", stage / "flow_state.csv.zst"
    if plain.exists():
        text = plain.read_text()
    elif packed.exists():
        text = subprocess.run(["zstd", "-q", "-d", "-c", str(packed)], check=True,
                              capture_output=True, text=True).stdout
    else:
        sys.exit(f"no flow_state.csv(.zst) in {stage}")
    # columns: step, time, kinetic_energy, vx, delta, yG_A, yG_B
    rows = [[float(x) for x in ln.split(",")] for ln in text.splitlines()
            if ln.strip() and not ln.startswith("#")]
    return [list(c) for c in zip(*rows)]


def species_counts(stage):
    """{name: count} of the stage's config.toml (the [[species]] tables)."""
    counts, name = {}, None
    for line in (stage / "config.toml").read_text().splitlines():
        line = line.strip()
        if line == "[[species]]":
            name = None
        elif m := re.match(r'name\s*=\s*"(\w+)"', line):
            name = m.group(1)
        elif (m := re.match(r"count\s*=\s*(\d+)", line)) and name:
            counts[name] = int(m.group(1))
    return counts


def fit_exp(t, y):
    """(y_f, y_0, tau, rms) of y = y_f - (y_f - y_0) exp(-t/tau), least squares."""
    def solve(tau):
        # y = y_f (1 - e) + y_0 e, e = exp(-t/tau): the 2 x 2 normal equations
        e = [math.exp(-ti / tau) for ti in t]
        s11 = sum((1 - x) ** 2 for x in e)
        s12 = sum((1 - x) * x for x in e)
        s22 = sum(x * x for x in e)
        b1 = sum((1 - x) * yi for x, yi in zip(e, y))
        b2 = sum(x * yi for x, yi in zip(e, y))
        det = s11 * s22 - s12 * s12
        if det == 0:
            return (float("nan"), float("nan")), float("inf")
        yf, y0 = (b1 * s22 - b2 * s12) / det, (s11 * b2 - s12 * b1) / det
        r2 = sum((yi - yf * (1 - x) - y0 * x) ** 2 for x, yi in zip(e, y))
        return (yf, y0), math.sqrt(r2 / len(y))

    lo, hi = math.log(10.0), math.log(TAU_MAX)
    g = (math.sqrt(5) - 1) / 2
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    for _ in range(60):
        if solve(math.exp(c))[1] < solve(math.exp(d))[1]:
            hi = d
        else:
            lo = c
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    tau = math.exp((lo + hi) / 2)
    (yf, y0), rms = solve(tau)
    return yf, y0, tau, rms


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("stage", type=pathlib.Path)
    ap.add_argument("--window", type=float, default=250.0)
    ap.add_argument("--last", type=int, default=8)
    ap.add_argument("--fit-from", type=float, default=50.0)
    a = ap.parse_args()
    j = read_journal(a.stage)
    n = species_counts(a.stage)
    na, nb = n.get("A", 0), n.get("B", 0)
    t, ke, vx, delta, ya, yb = j[1], j[2], j[3], j[4], j[5], j[6]

    def mean(col, lo, hi):
        v = [c for c, ti in zip(col, t) if lo <= ti < hi]
        return sum(v) / len(v) if v else None

    print(f"{a.stage}: t = {t[0]:g} to {t[-1]:g}, {len(t)} samples; N_A = {na}, N_B = {nb}")
    print("window | mean v_x | delta | y_G,A | y_G,B | B - A | y_mix | A - mix | B - mix | KE")
    w_end = math.floor(t[-1] / a.window) * a.window
    starts = [w_end - a.window * (k + 1) for k in range(a.last)][::-1]
    for s in starts:
        if s < 0 or mean(ya, s, s + a.window) is None:
            continue
        hi = s + a.window
        mya, myb = mean(ya, s, hi), mean(yb, s, hi)
        mix = (na * mya + nb * myb) / (na + nb)
        print(f"{s:g}-{hi:g} | {mean(vx, s, hi):.3f} | {mean(delta, s, hi):.2f} | "
              f"{mya:.3f} | {myb:.3f} | {myb - mya:+.3f} | {mix:.3f} | {mya - mix:+.3f} | "
              f"{myb - mix:+.3f} | {mean(ke, s, hi):.4g}")
    tf = [ti for ti in t if ti >= a.fit_from]
    for name, y in (("A", ya), ("B", yb)):
        yy = [yi for yi, ti in zip(y, t) if ti >= a.fit_from]
        yf, y0, tau, rms = fit_exp(tf, yy)
        if tau > 0.99 * TAU_MAX:
            print(f"fit {name} (t >= {a.fit_from:g}): no saturation in the journal "
                  f"(tau at the search's bound, {TAU_MAX:g}); rms {rms:.3f} d")
            continue
        print(f"fit {name} (t >= {a.fit_from:g}): y_f = {yf:.3f} d, y_0 = {y0:.3f} d, "
              f"tau = {tau:.0f}, rms {rms:.3f} d")


if __name__ == "__main__":
    main()
