#!/usr/bin/env python
"""Regenerate the datasets bundled with bayes_bw, bit for bit, from fixed seeds.

Every dataset is Eq. 15 synthetic data of the present model (Eq. 6a-c): a
noise-free excitation, the simulated restoring force, and multiplicative noise
``x~ = x + eps |x| n1``, ``z~ = z + eps |z| n2`` on both signals, drawn from
``numpy.random.default_rng(seed)``. Each is written as ``NAME.csv`` (columns
``t, x, z, x_true, z_true``) and ``NAME.json`` (truth, eps, seed, excitation,
description) into the package folder ``bayes_bw/datasets/``, from which
:func:`bayes_bw.load_dataset` reads them. See ``data/README.md``.

Usage::

    python data/make_datasets.py            # rewrite bayes_bw/datasets/
    python data/make_datasets.py --check    # regenerate in a temporary folder, compare bytes (exit 1 on a difference)
    python data/make_datasets.py --list     # names and descriptions
    python data/make_datasets.py --out DIR  # write somewhere else
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE_DIR = REPO / "bayes_bw" / "datasets"
if str(REPO) not in sys.path:  # use the bayes_bw of this source tree
    sys.path.insert(0, str(REPO))

from bayes_bw import CANONICAL_TRUTH, harmonic, rail_unevenness, swept_sine, synthetic  # noqa: E402

#: Table 5 of the paper: the present model identified from experiments at 3, 5 and 7 Hz.
TABLE5 = {
    3: dict(c=0.0240, m=0.7973, alpha=0.8300, beta=0.1265, gamma=-0.0352, n=5.1540),
    5: dict(c=0.0117, m=0.8973, alpha=0.7994, beta=0.0992, gamma=-0.0201, n=4.8739),
    7: dict(c=0.0083, m=0.9165, alpha=0.7907, beta=0.1166, gamma=-0.0265, n=4.5509),
}
#: Table 6 of the paper: the present model identified from the swept-sine experiment (Fig. 12).
TABLE6 = dict(c=0.0055, m=0.7700, alpha=0.9614, beta=1.1226, gamma=-0.6724, n=2.8639)

#: Displacement amplitude of the Table 5 harmonic records. For every row the
#: stick line ``alpha x`` meets the Bouc-Wen bound ``(alpha/(beta+gamma))^(1/n)``
#: near x = 2 (1.85, 2.01 and 2.04 at 3, 5, 7 Hz), as x = 1 does for the
#: Section 3.4 truth; at x0 = 2 z_BW reaches 94-98 % of its bound, so the loop
#: shows both the stick branch and the slip plateau.
TABLE5_AMPLITUDE = 2.0
#: Amplitude at 1 Hz of the swept sine. The Table 6 bound is 1.30 (stick line
#: meets it at x = 1.36); with 3.0 the start of the sweep drives z_BW into full
#: slip, and the -30 dB/decade decay (amplitude ~ f^-1.5 for a linear sweep)
#: brings the top of the band (0.095 at 10 Hz) into the stick regime.
SWEEP_AMPLITUDE = 3.0

FS = 200.0
CYCLES = 10


@dataclass(frozen=True)
class Spec:
    """How one bundled dataset is made."""

    name: str
    group: str
    reference: str
    description: str
    params: dict
    excitation: str  # "harmonic", "swept_sine" or "rail_unevenness"
    excitation_args: dict
    eps: float
    seed: int
    notes: dict = field(default_factory=dict)

    def build_excitation(self):
        maker = {"harmonic": harmonic, "swept_sine": swept_sine, "rail_unevenness": rail_unevenness}
        return maker[self.excitation](**self.excitation_args)


def _pct(eps: float) -> str:
    return f"{eps * 100:g}"


def _specs() -> list[Spec]:
    specs = []
    canon = dict(CANONICAL_TRUTH)
    # Section 3.4: Table 2 (3 Hz, noise 1-10 %) and Table 3 (1-7 Hz at 5 %); 3 Hz at 5 % is in both.
    cases = [(3, 0.01, 3101), (3, 0.02, 3102), (3, 0.05, 3105), (3, 0.10, 3110),
             (1, 0.05, 1105), (5, 0.05, 5105), (7, 0.05, 7105)]
    for f, eps, seed in cases:
        tables = "Tables 2 and 3" if (f == 3 and eps == 0.05) else ("Table 2" if f == 3 else "Table 3")
        specs.append(Spec(
            name=f"harmonic_{f}hz_{_pct(eps)}pct",
            group="section_3_4",
            reference=f"Section 3.4, {tables}",
            description=(f"Section 3.4 truth, harmonic x = sin(2 pi {f} t), {CYCLES} cycles at {FS:g} Hz, "
                         f"Eq. 15 noise {_pct(eps)} % on x and z"),
            params=canon,
            excitation="harmonic",
            excitation_args=dict(amplitude=1.0, frequency=float(f), fs=FS, cycles=CYCLES),
            eps=eps, seed=seed,
        ))
    # Table 5: the experimental per-frequency estimates as truth, 2 % noise.
    for f, seed in [(3, 5003), (5, 5005), (7, 5007)]:
        specs.append(Spec(
            name=f"table5_{f}hz",
            group="table5",
            reference="Section 4, Table 5",
            description=(f"Table 5 {f} Hz parameters, harmonic x = {TABLE5_AMPLITUDE:g} sin(2 pi {f} t), "
                         f"{CYCLES} cycles at {FS:g} Hz, Eq. 15 noise 2 % on x and z"),
            params=dict(TABLE5[f]),
            excitation="harmonic",
            excitation_args=dict(amplitude=TABLE5_AMPLITUDE, frequency=float(f), fs=FS, cycles=CYCLES),
            eps=0.02, seed=seed,
            notes={"amplitude_rule": "x0 = 2: the stick line alpha*x meets the Bouc-Wen bound "
                                     "(alpha/(beta+gamma))^(1/n) near x = 2 for every Table 5 row"},
        ))
    # Section 4, Fig. 12: swept sine with a -30 dB/decade displacement spectrum, Table 6 truth.
    specs.append(Spec(
        name="swept_sine_table6",
        group="multi_frequency",
        reference="Section 4, Fig. 12, Table 6",
        description=("Table 6 parameters, linear sine sweep 1-10 Hz over 20 s at 200 Hz with a -30 dB/decade "
                     f"displacement spectrum (amplitude {SWEEP_AMPLITUDE:g} at 1 Hz), Eq. 15 noise 2 % on x and z"),
        params=dict(TABLE6),
        excitation="swept_sine",
        excitation_args=dict(f_start=1.0, f_stop=10.0, duration=20.0, fs=FS, amplitude=SWEEP_AMPLITUDE,
                             slope_db_per_decade=-30.0, sweep="linear"),
        eps=0.02, seed=6001,
        notes={"amplitude_rule": "amplitude 3 at 1 Hz drives z_BW into full slip at the start of the sweep; "
                                 "the amplitude falls as f^-1.5 to 0.095 at 10 Hz"},
    ))
    # Section 4, Fig. 11: random rail-unevenness input, Section 3.4 truth.
    specs.append(Spec(
        name="rail_unevenness",
        group="random_input",
        reference="Section 4, Fig. 11",
        description=("Section 3.4 truth, Gaussian rail-unevenness displacement (rms 0.5, band 0.5-10 Hz, "
                     "-30 dB/decade, profile seed 11), 20 s at 200 Hz, Eq. 15 noise 2 % on x and z"),
        params=canon,
        excitation="rail_unevenness",
        excitation_args=dict(duration=20.0, fs=FS, band=(0.5, 10.0), rms=0.5, slope_db_per_decade=-30.0,
                             seed=11),
        eps=0.02, seed=7001,
    ))
    return specs


SPECS: list[Spec] = _specs()


def make(spec: Spec):
    """The :class:`bayes_bw.data.Dataset` of one spec (deterministic)."""
    exc = spec.build_excitation()
    data = synthetic("present", spec.params, exc, noise=spec.eps, seed=spec.seed, noise_on="both",
                     name=spec.name)
    prov = {
        "description": spec.description,
        "group": spec.group,
        "reference": spec.reference,
        "generator": "data/make_datasets.py (bayes_bw.synthetic)",
        "seed": spec.seed,
        "noise_model": data.provenance["noise_model"],
        "noise_on": "both",
        "z0": 0.0,
        "excitation": data.provenance["excitation"],
    }
    if "fundamental" in data.provenance:
        prov["fundamental"] = data.provenance["fundamental"]
    prov.update(spec.notes)
    data.provenance = prov
    data.units = {"t": "s"}  # x and z in the units of Section 3.4 (dimensionless): none recorded
    return data


def write_all(out_dir: Path, specs=None, *, verbose: bool = True) -> list[Path]:
    """Write every dataset (CSV + JSON) into ``out_dir``; return the CSV paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for spec in specs or SPECS:
        path = make(spec).to_csv(out_dir / f"{spec.name}.csv")
        for p in (path, path.with_suffix(".json")):  # atomic writes leave 0600; data files are world-readable
            p.chmod(0o644)
        paths.append(path)
        if verbose:
            size = path.stat().st_size + path.with_suffix(".json").stat().st_size
            print(f"wrote {path.name:28s} {size / 1024:7.1f} KB  {spec.description}")
    return paths


def _expected_files(specs=None) -> set[str]:
    return {f"{s.name}{ext}" for s in (specs or SPECS) for ext in (".csv", ".json")}


def _describe_difference(new: Path, old: Path) -> str:
    """First differing line and, for CSV files, the largest numeric difference."""
    a, b = new.read_text().splitlines(), old.read_text().splitlines()
    first = next((i for i, (u, v) in enumerate(zip(a, b), start=1) if u != v), min(len(a), len(b)) + 1)
    msg = f"first difference at line {first}"
    if len(a) != len(b):
        msg += f"; {len(a)} lines regenerated, {len(b)} committed"
    if new.suffix == ".csv" and len(a) == len(b) and a[0] == b[0]:
        worst = 0.0
        for ra, rb in zip(csv.reader(a[1:]), csv.reader(b[1:])):
            for u, v in zip(ra, rb):
                u, v = float(u), float(v)
                worst = max(worst, abs(u - v) / max(abs(u), abs(v), 1e-300))
        msg += f"; largest relative difference {worst:.3g}"
    return msg


def check(target: Path = PACKAGE_DIR, specs=None) -> list[str]:
    """Regenerate into a temporary folder and compare bytes with ``target``.

    Returns a list of problems (empty when every file is identical and
    ``target`` holds no other dataset files).
    """
    target = Path(target)
    problems = []
    with tempfile.TemporaryDirectory(prefix="bayes_bw_datasets_") as tmp:
        write_all(Path(tmp), specs, verbose=False)
        for name in sorted(_expected_files(specs)):
            new, old = Path(tmp) / name, target / name
            if not old.is_file():
                problems.append(f"{name}: missing from {target}")
            elif new.read_bytes() != old.read_bytes():
                problems.append(f"{name}: differs ({_describe_difference(new, old)})")
    present = {p.name for p in target.glob("*.csv")} | {p.name for p in target.glob("*.json")}
    for name in sorted(present - _expected_files(specs)):
        problems.append(f"{name}: in {target} but not made by this script")
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true",
                        help="regenerate in a temporary folder and compare bytes with the committed files "
                        "(exit status 1 on a difference)")
    parser.add_argument("--out", type=Path, default=PACKAGE_DIR, help="output folder (default: %(default)s)")
    parser.add_argument("--list", action="store_true", help="print names and descriptions, write nothing")
    args = parser.parse_args(argv)
    if args.list:
        for s in SPECS:
            print(f"{s.name:24s} {s.description}")
        return 0
    if args.check:
        problems = check(args.out)
        for p in problems:
            print(p)
        if problems:
            print(f"{len(problems)} difference(s): run `python data/make_datasets.py` to regenerate")
            return 1
        print(f"{len(SPECS)} datasets reproduced bit for bit in {args.out}")
        return 0
    write_all(args.out)
    if args.out.resolve() == PACKAGE_DIR.resolve():
        stale = sorted(({p.name for p in PACKAGE_DIR.glob("*.csv")} | {p.name for p in PACKAGE_DIR.glob("*.json")})
                       - _expected_files())
        for name in stale:
            (PACKAGE_DIR / name).unlink()
            print(f"removed stale {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
