#!/usr/bin/env python3
"""Compare the dense-region averages of several runs' steady profiles, row by row.

    python3 tools/compare_profiles.py RUN_DIR... [--csv OUT.csv]

Each RUN_DIR is a run or study-stage directory (its analysis/profiles.json and flow_state.json)
or an analysis directory. One row per run, in the order given: the averaging window, the flow
state's verdict, and the depth averages of the dense region with their standard errors (over the
run's independent averaging sets, as profiles.json gives them). Below it, each run against the
one before it: the change of every quantity in units of the combined standard error, z =
(b - a) / sqrt(se_a^2 + se_b^2), and in per cent. A claim that a quantity "rises" from one run
to the next needs z > 3 here; |z| < 2 is "the same within errors".

v_x is the mixture's dense-region velocity: the species' v_x weighted by their volume fractions
there (phi_dense), i.e. a volume-weighted mean; its error is the weighted sum of the species'
errors (an upper bound: the species move together, so their errors are correlated). |tau_xy| is
the magnitude of profiles.json's tau_xy (negative down the chute). The other columns are
profiles.json's own depth averages. A value profiles.json holds as null (NaN: one averaging set,
or a species absent from the dense region) prints as nan.
"""
import argparse
import csv
import json
import math
import os
import sys

# (column, label, unit, how to read it from profiles.json)
QUANTITIES = [
    ("delta", "delta", "d", lambda p: p["delta"]),
    ("vx", "v_x", "sqrt(gd)", lambda p: mixture_vx(p)),
    ("gamma_dot", "gamma_dot", "sqrt(g/d)", lambda p: p["gamma_dot"]),
    ("tau_xy", "|tau_xy|", "mg/d^2", lambda p: magnitude(p["tau_xy"])),
    ("pressure", "P", "mg/d^2", lambda p: p["pressure"]),
    ("phi", "phi", "-", lambda p: p["phi"]),
    ("mu", "mu", "-", lambda p: p["mu"]),
    ("I", "I", "-", lambda p: p["inertial_number"]),
    ("mid_slope", "d(phi_B/phi)/dy", "1/d", lambda p: slope(p)),
]


def magnitude(q):
    return {"mean": abs(q["mean"]), "err": q["err"]}


def slope(p):
    s = p.get("mid_slope") or {}
    return {"mean": s.get("value", float("nan")), "err": s.get("err", float("nan"))}


def mixture_vx(p):
    """The dense-region v_x of the mixture: the species' v_x weighted by their phi there, with
    the weighted sum of their errors (the species' errors are correlated)."""
    sp = [s for s in p["species"] if not math.isnan(s["phi_dense"]["mean"])
          and not math.isnan(s["vx_dense"]["mean"])]
    w = [s["phi_dense"]["mean"] for s in sp]
    tot = sum(w)
    if not sp or tot <= 0:
        return {"mean": float("nan"), "err": float("nan")}
    mean = sum(wi * s["vx_dense"]["mean"] for wi, s in zip(w, sp)) / tot
    err = sum(wi * s["vx_dense"]["err"] for wi, s in zip(w, sp)) / tot
    return {"mean": mean, "err": err}


def nan_for_null(x):
    """profiles.json writes NaN as null: read it back as NaN, everywhere."""
    if x is None:
        return float("nan")
    if isinstance(x, dict):
        return {k: nan_for_null(v) for k, v in x.items()}
    if isinstance(x, list):
        return [nan_for_null(v) for v in x]
    return x


def load(d):
    for cand in (os.path.join(d, "analysis", "profiles.json"), os.path.join(d, "profiles.json")):
        if os.path.isfile(cand):
            prof = nan_for_null(json.load(open(cand)))
            break
    else:
        sys.exit(f"compare_profiles: no profiles.json in {d} or {d}/analysis")
    state = None
    # the flow guard writes it beside the analysis directory (a run's or stage's own folder)
    here = os.path.dirname(cand)
    for cand in (os.path.join(here, "flow_state.json"),
                 os.path.join(os.path.dirname(here), "flow_state.json")):
        if os.path.isfile(cand):
            state = json.load(open(cand))
            break
    return prof, state


def verdict(state):
    """The flow state in words: arrested, steady from when, or not steady at the last check
    (with the signals that disagreed)."""
    if state is None:
        return "no flow_state.json"
    if state.get("arrested_at") is not None:
        return f"ARRESTED at {state['arrested_at']}"
    st = state.get("steady")
    if st:
        return f"steady from {st['steady_from']:g} (verdict at {st['reached_at']:g})"
    last = state.get("last_check")
    if last:
        off = [s["name"] for s in last["signals"] if not s.get("agrees", True)]
        return f"not steady at {last['at']:g} ({', '.join(off)} disagree)"
    return "not checked yet"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--csv", help="also write the rows here")
    a = ap.parse_args()
    rows = []
    for d in a.dirs:
        prof, state = load(d)
        vals = {c: get(prof) for c, _, _, get in QUANTITIES}
        rows.append((d, prof, state, vals))

    print("| run | beta [deg] | window | flow state | " + " | ".join(
        f"{lab} [{u}]" for _, lab, u, _ in QUANTITIES) + " |")
    print("|" + "---|" * (4 + len(QUANTITIES)))
    for d, prof, state, vals in rows:
        cells = [f"{vals[c]['mean']:.5g} ± {vals[c]['err']:.2g}" for c, _, _, _ in QUANTITIES]
        print(f"| {os.path.basename(os.path.normpath(d))} | {prof['angle_deg']:g} | "
              f"{prof['t_first']:g}–{prof['t_last']:g} ({prof['n_sets']:g} sets) | "
              f"{verdict(state)} | " + " | ".join(cells) + " |")
    if len(rows) > 1:
        print()
        print("| change | " + " | ".join(lab for _, lab, _, _ in QUANTITIES) + " |")
        print("|" + "---|" * (1 + len(QUANTITIES)))
        for (da, pa, _, va), (db, pb, _, vb) in zip(rows, rows[1:]):
            cells = []
            for c, _, _, _ in QUANTITIES:
                x, y = va[c], vb[c]
                se = math.hypot(x["err"], y["err"])
                z = (y["mean"] - x["mean"]) / se if se > 0 else float("nan")
                pct = 100 * (y["mean"] - x["mean"]) / abs(x["mean"]) if x["mean"] else float("nan")
                cells.append(f"{pct:+.2f} % (z {z:+.1f})")
            print(f"| {pa['angle_deg']:g}° → {pb['angle_deg']:g}° | " + " | ".join(cells) + " |")
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["run", "angle_deg", "t_first", "t_last", "n_sets", "flow_state"]
                       + [h for c, _, u, _ in QUANTITIES for h in (f"{c} [{u}]", f"{c}_err [{u}]")])
            for d, prof, state, vals in rows:
                w.writerow([d, prof["angle_deg"], prof["t_first"], prof["t_last"], prof["n_sets"],
                            verdict(state)]
                           + [x for c, _, _, _ in QUANTITIES for x in (vals[c]["mean"], vals[c]["err"])])


if __name__ == "__main__":
    main()
