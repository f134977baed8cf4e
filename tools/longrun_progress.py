#!/usr/bin/env python3
"""How far a long study stage has got, from its flow journal: the numbers that
examples/longruns/README.md and examples/README.md quote for runs in progress.

    python3 tools/longrun_progress.py STAGE_DIR [--window 250] [--last 8] [--fit-from 50]
                                                [--until T]

STAGE_DIR is a stage of a study (`runs/study-EV2-full/graded/01-graded-dynamics`) or of a
carry (`examples/longruns/EV2-full/graded/01-graded-dynamics`): it reads `flow_state.csv`
(or `flow_state.csv.zst`, through the `zstd` command) and the species counts of
`config.toml`. Printed, per window of `--window` time units (the last `--last` windows):
mean v_x [sqrt(gd)], delta [d], y_G of A and B [d], B - A, and A and B against the mixed
reference, the number mean of all bodies' heights in the window,
    y_mix = (N_A y_G,A + N_B y_G,B) / (N_A + N_B),
so that a species is above the fully mixed state only where its y_G - y_mix > 0, with the
standard error of y_G - y_mix from 5 consecutive blocks of the window (a window that still
drifts has the drift in its error). Then, for
each species, the fit y_G(t) = y_f - (y_f - y_0) exp(-t / tau) over t >= --fit-from: tau by a
golden-section search of the residual, y_f and y_0 by linear least squares at each tau
(pure Python, so that it runs on a fresh machine without numpy). As the study's own fit, it
is refused when tau is beyond 3 times the span fitted and marked extrapolated beyond the span.
The fit is a description of the journal so far, not a result: it moves while the run goes on;
`--until T` uses the journal up to T only, so that a number quoted at T can be reproduced from a
later carry. Only complete rows count (a live journal may end in a partial line).
"""
import argparse
import math
import pathlib
import re
import subprocess
import sys

TAU_MAX = 1e7  # the upper end of the search for tau [sqrt(d/g)]
BLOCKS = 5  # blocks per window for the errors of A - mix and B - mix


def read_journal(stage):
    plain, packed = stage / "flow_state.csv", stage / "flow_state.csv.zst"
    if plain.exists():
        text = plain.read_text()
    elif packed.exists():
        try:
            out = subprocess.run(["zstd", "-q", "-d", "-c", str(packed)],
                                 capture_output=True, text=True)
        except FileNotFoundError:
            sys.exit(f"{packed}: the zstd command is needed to read it (apt-get install zstd)")
        if out.returncode != 0:
            sys.exit(f"{packed}: zstd failed: {out.stderr.strip()}")
        text = out.stdout
    else:
        sys.exit(f"no flow_state.csv(.zst) in {stage}")
    # columns: step, time, kinetic_energy, vx, delta, yG_A, yG_B; complete rows only
    rows = []
    for ln in text.split("\n")[:-1]:  # the text after the last newline may be partial
        if ln.startswith("#"):
            continue
        try:
            row = [float(x) for x in ln.split(",")]
        except ValueError:
            continue
        if len(row) == 7:
            rows.append(row)
    if not rows:
        sys.exit(f"{stage}: no complete samples in its journal yet")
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
    """(y_f, y_0, tau, rms) of y = y_f - (y_f - y_0) exp(-(t - t_0)/tau), least squares, with
    t_0 the first time (so y_0 is the fitted start)."""
    t0 = t[0]

    def solve(tau):
        # y = y_f (1 - e) + y_0 e, e = exp(-(t - t_0)/tau): the 2 x 2 normal equations
        e = [math.exp(-(ti - t0) / tau) for ti in t]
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
    ap.add_argument("--until", type=float, default=math.inf)
    a = ap.parse_args()
    j = read_journal(a.stage)
    n = species_counts(a.stage)
    na, nb = n.get("A", 0), n.get("B", 0)
    if na + nb == 0:
        sys.exit(f"{a.stage}/config.toml: no species named A and B with counts")
    keep = [k for k, ti in enumerate(j[1]) if ti <= a.until
            and all(math.isfinite(c[k]) for c in j)]
    if not keep:
        sys.exit(f"{a.stage}: no finite samples up to t = {a.until:g}")
    t, ke, vx, delta, ya, yb = ([c[k] for k in keep] for c in j[1:7])

    def mean(col, lo, hi):
        v = [c for c, ti in zip(col, t) if lo <= ti < hi]
        return sum(v) / len(v) if v else None

    def block_se(col, lo, hi):
        """Standard error of the mean of `col` over [lo, hi) from BLOCKS consecutive blocks (the
        study's steadiness test cuts its windows alike); None with fewer than 2 filled blocks."""
        w = (hi - lo) / BLOCKS
        m = [x for x in (mean(col, lo + b * w, lo + (b + 1) * w) for b in range(BLOCKS))
             if x is not None]
        if len(m) < 2:
            return None
        mu = sum(m) / len(m)
        return math.sqrt(sum((x - mu) ** 2 for x in m) / (len(m) - 1) / len(m))

    # A - y_mix = N_B (y_A - y_B) / (N_A + N_B), so its error is that of y_B - y_A, scaled
    diff = [b - a_ for a_, b in zip(ya, yb)]

    print(f"{a.stage}: t = {t[0]:g} to {t[-1]:g}, {len(t)} samples; N_A = {na}, N_B = {nb}")
    print("window | mean v_x | delta | y_G,A | y_G,B | B - A | y_mix | A - mix | B - mix | KE")
    w_end = math.floor(t[-1] / a.window) * a.window
    starts = [w_end - a.window * (k + 1) for k in range(a.last)][::-1]
    for s in starts:
        # windows from --fit-from on (the lattice's collapse is not a flow state)
        if s < a.fit_from - 1e-9 and s + a.window <= a.fit_from:
            continue
        if s < 0 or mean(ya, s, s + a.window) is None:
            continue
        hi = s + a.window
        mya, myb = mean(ya, s, hi), mean(yb, s, hi)
        mix = (na * mya + nb * myb) / (na + nb)
        se = block_se(diff, s, hi)
        ea = f" ± {nb * se / (na + nb):.3f}" if se is not None else ""
        eb = f" ± {na * se / (na + nb):.3f}" if se is not None else ""
        print(f"{s:g}-{hi:g} | {mean(vx, s, hi):.3f} | {mean(delta, s, hi):.2f} | "
              f"{mya:.3f} | {myb:.3f} | {myb - mya:+.3f} | {mix:.3f} | {mya - mix:+.3f}{ea} | "
              f"{myb - mix:+.3f}{eb} | {mean(ke, s, hi):.4g}")
    tf = [ti for ti in t if ti >= a.fit_from]
    span = tf[-1] - tf[0] if tf else 0.0
    what = f"t = {a.fit_from:g} to {tf[-1]:g}" if tf else ""
    for name, y in (("A", ya), ("B", yb)):
        yy = [yi for yi, ti in zip(y, t) if ti >= a.fit_from]
        if len(yy) < 4:
            print(f"fit {name}: fewer than 4 samples from t = {a.fit_from:g}; not fitted")
            continue
        yf, y0, tau, rms = fit_exp(tf, yy)
        if tau > 3 * span:
            print(f"fit {name} ({what}): refused, tau = {tau:.3g} is beyond 3 x the span "
                  f"fitted ({span:g}): no saturation seen; rms {rms:.3f} d")
            continue
        flag = ", extrapolated (tau beyond the span fitted)" if tau > span else ""
        print(f"fit {name} ({what}): y_f = {yf:.3f} d, y_0 = {y0:.3f} d, "
              f"tau = {tau:.0f}{flag}, rms {rms:.3f} d")


if __name__ == "__main__":
    main()
