#!/usr/bin/env python3
"""The two species side by side, from one analysis: the numbers that examples/README.md's
findings 5 (equal v_x of A and B) and 8 (rotation against the continuum's ½ γ̇) quote.

    python3 tools/species_profiles.py DIR [--prefix steady_]

DIR is an analysis directory (`granflow replay --out OUT` writes OUT/analysis/) or a study's
report directory (then `--prefix steady_`, for steady_profiles.csv/json and
steady_rotation.json). It reads profiles.csv, profiles.json and rotation.json and prints:

- v_x of A and of B, number means over the dense region [sqrt(gd)], with their standard
  errors over the averaging sets (as the profiles consumer made them);
- the difference v_x,B - v_x,A over the dense region, taken set by set (`vx_dense_minus_first`),
  with its standard error over the sets: A and B share the flow's drift and fluctuations, which
  this error leaves out;
- slab by slab in the dense region, |v_x,A - v_x,B| over the standard error of the difference
  (column vx_B_minus_A; in a report written before that column, the combined error
  sqrt(err_A^2 + err_B^2), which counts the shared drift twice: a lenient test), its largest
  and its mean value, and the largest |v_x,A - v_x,B| as a fraction of the slab's v_x;
- each species' |mean omega_z| / (½|γ̇|) over the dense region with its error, and where it lies
  against 1 (the continuum value) in standard errors.

Pure Python, so that it runs on a fresh machine without numpy.
"""
import argparse
import csv
import json
import math
import pathlib
import sys


def num(x):
    """A JSON number, or NaN where the analysis wrote null (an error of one set, no frame)."""
    return math.nan if x is None else float(x)


def load(dir_, prefix):
    prof = json.loads((dir_ / f"{prefix}profiles.json").read_text())
    rot = json.loads((dir_ / f"{prefix}rotation.json").read_text())
    with open(dir_ / f"{prefix}profiles.csv", newline="") as f:
        rows = list(csv.reader(f))
    names = [h.split(" [")[0] for h in rows[0]]
    slabs = [dict(zip(names, (float(x) if x not in ("", "NaN") else math.nan for x in r)))
             for r in rows[1:] if r]
    return prof, rot, slabs


def slab_differences(slabs, lo, hi, paired):
    """Per slab centred in [lo, hi]: |v_x,A - v_x,B| over its standard error (with `paired`,
    the error over sets of the difference itself, column vx_B_minus_A; else the combined error
    of the two means), and |v_x,A - v_x,B| / v_x (the mass-weighted mean of the slab)."""
    z, rel = [], []
    for s in slabs:
        if not lo <= s["y_mid"] <= hi:
            continue
        if paired:
            se, dv = s["vx_B_minus_A_err"], abs(s["vx_B_minus_A"])
        else:
            se, dv = math.hypot(s["vx_A_err"], s["vx_B_err"]), abs(s["vx_A"] - s["vx_B"])
        if se > 0 and math.isfinite(se):
            z.append(dv / se)
        if math.isfinite(s["vx"]) and s["vx"] != 0 and math.isfinite(dv):
            rel.append(dv / abs(s["vx"]))
    return z, rel


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", type=pathlib.Path)
    ap.add_argument("--prefix", default="")
    a = ap.parse_args()
    try:
        prof, rot, slabs = load(a.dir, a.prefix)
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"species_profiles: {a.dir}: {e}")
    lo, hi = prof["dense_region"]
    print(f"{prof.get('label', '')}: t = {num(prof['t_first']):.1f} .. {num(prof['t_last']):.1f}, "
          f"{prof['n_sets']} sets, delta = {num(prof['delta']['mean']):.2f} d, "
          f"dense region y = {lo:.2f} .. {hi:.2f} d")
    for s in prof["species"]:
        v = s["vx_dense"]
        print(f"  v_x {s['species']['letter']} (dense): {num(v['mean']):.3f} ± {num(v['err']):.3f} "
              "sqrt(gd)")
    paired = bool(slabs) and "vx_B_minus_A" in slabs[0]
    for s in prof["species"][1:]:
        d = s.get("vx_dense_minus_first")
        if d is not None:
            print(f"  v_x {s['species']['letter']} - v_x A (dense, the difference set by set): "
                  f"{num(d['mean']):+.4f} ± {num(d['err']):.4f} sqrt(gd)")
    z, rel = slab_differences(slabs, lo, hi, paired)
    kind = "SE of the difference" if paired else "combined SE"
    if z and rel:
        print(f"  |v_x,A - v_x,B| / {kind} over {len(z)} dense slabs: "
              f"largest {max(z):.2f}, mean {sum(z) / len(z):.2f}; "
              f"|v_x,A - v_x,B| / v_x: largest {100 * max(rel):.2f} %")
    else:
        print("  |v_x,A - v_x,B| per slab: no dense slab with finite errors")
    g = rot["half_abs_gamma_dot"]
    print(f"  ½|γ̇| (dense): {num(g['mean']):.4f} ± {num(g['err']):.4f} sqrt(g/d)")
    for s in rot["species"]:
        r = s["ratio_to_half_shear"]
        mean, err = num(r["mean"]), num(r["err"])
        off = (mean - 1.0) / err if err > 0 else math.nan
        side = "above" if mean > 1 else "below"
        print(f"  |mean ω_z,{s['letter']}| / (½|γ̇|): {mean:.3f} ± {err:.3f} "
              f"({side} 1 by {abs(off):.1f} SE)")

if __name__ == "__main__":
    main()
