"""The records of a batch: CSV files, bundled datasets, or synthetic records described by a spec.

A :class:`Record` is a small, picklable description of one input -- what a
worker needs to load the data, not the data themselves -- plus the sampler
options that differ from the batch's (a study's per-record seed, a fixed
noise level, ...) and free metadata (``meta``) copied into its row of the
table. Its :meth:`Record.spec` is JSON and part of the fingerprint that tells
a finished run directory of this record from one of another problem.

Record names become directory names under the batch's output folder: letters,
digits, ``.``, ``_`` and ``-``, starting with a letter or digit.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Record", "csv_record", "dataset_record", "synthetic_record", "synthetic_records", "records_from_inputs"]

KINDS = ("csv", "dataset", "synthetic")
EXCITATIONS = ("harmonic", "swept", "rail")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


def check_name(name) -> str:
    """A record name usable as a directory name, or ValueError."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"record name must be 1-100 letters, digits, '.', '_' or '-' starting with a letter or "
                         f"digit, got {name!r}")
    return name


def _json_clean(name: str, value):
    """``value`` as plain JSON (round trip), or ValueError naming ``name``."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be JSON-serialisable with finite numbers, got {value!r} ({exc})") from None


@dataclass(frozen=True)
class Record:
    """One input of a batch.

    Attributes
    ----------
    name : str
        Unique within the batch; the run directory is ``OUT/name``.
    kind : {"csv", "dataset", "synthetic"}
    source : str or dict
        The CSV path, the bundled dataset name, or the synthetic spec
        (see :func:`synthetic_record`).
    options : dict
        Keyword arguments of :func:`bayes_bw.sampler.sample` that override
        the batch's for this record (JSON values: ``seed``, ``eps``,
        ``priors``, ...).
    meta : dict
        Free JSON metadata, copied into the record's row (e.g. the index of
        a study's draw and the seed of its analysis).
    """

    name: str
    kind: str
    source: Any
    options: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        check_name(self.name)
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.kind == "synthetic":
            if not isinstance(self.source, Mapping):
                raise TypeError(f"source of a synthetic record must be a dict spec, got {type(self.source).__name__}")
            object.__setattr__(self, "source", _json_clean("source", dict(self.source)))
        elif not isinstance(self.source, (str, Path)):
            raise TypeError(f"source of a {self.kind} record must be a path or name, got {type(self.source).__name__}")
        else:
            object.__setattr__(self, "source", str(self.source))
        if not isinstance(self.options, Mapping):
            raise TypeError(f"options must be a dict, got {type(self.options).__name__}")
        if not isinstance(self.meta, Mapping):
            raise TypeError(f"meta must be a dict, got {type(self.meta).__name__}")
        object.__setattr__(self, "options", _json_clean("options", dict(self.options)))
        object.__setattr__(self, "meta", _json_clean("meta", dict(self.meta)))

    def spec(self) -> dict:
        """The record as JSON (a CSV path is made absolute)."""
        src = self.source
        if self.kind == "csv":
            src = str(Path(src).resolve())
        return {"name": self.name, "kind": self.kind, "source": src, "options": self.options, "meta": self.meta}

    def load(self):
        """The :class:`~bayes_bw.data.Dataset` of this record."""
        if self.kind == "csv":
            from ..data import read_csv

            data = read_csv(self.source)
        elif self.kind == "dataset":
            from ..datasets import load_dataset

            data = load_dataset(self.source)
        else:
            data = _make_synthetic(self.source, self.name)
        return data


def _make_excitation(spec: Mapping):
    from ..excitation import harmonic, rail_unevenness, swept_sine

    spec = dict(spec)
    kind = spec.pop("kind", "harmonic")
    makers = {"harmonic": harmonic, "swept": swept_sine, "rail": rail_unevenness}
    if kind not in makers:
        raise ValueError(f"excitation kind must be one of {', '.join(EXCITATIONS)}, got {kind!r}")
    if kind == "rail" and "band" in spec:
        spec["band"] = tuple(spec["band"])
    try:
        return makers[kind](**spec)
    except TypeError as exc:
        raise ValueError(f"excitation {kind!r}: {exc}") from None


def _make_synthetic(spec: Mapping, name: str):
    from ..data import synthetic

    exc = _make_excitation(spec.get("excitation", {"kind": "harmonic"}))
    return synthetic(spec.get("model", "present"), spec["params"], exc, noise=float(spec.get("noise", 0.0)),
                     seed=spec.get("seed", 0), noise_on=spec.get("noise_on", "both"), name=name)


def csv_record(path, name: str | None = None, *, options: Mapping | None = None, meta: Mapping | None = None) -> Record:
    """A record read from a CSV file (with its JSON sidecar, if any); named after the file by default."""
    path = Path(path)
    if name is None:
        name = re.sub(r"[^A-Za-z0-9._-]", "_", path.stem).lstrip("._-")[:100] or "record"
    # absolute: a worker may run in another folder
    return Record(name, "csv", str(path.resolve()), dict(options or {}), dict(meta or {}))


def dataset_record(name: str, *, options: Mapping | None = None, meta: Mapping | None = None) -> Record:
    """A bundled dataset (:func:`bayes_bw.list_datasets`) as a record."""
    from ..datasets import list_datasets

    if name not in list_datasets():
        raise ValueError(f"unknown dataset {name!r}; available datasets: {', '.join(list_datasets())}")
    return Record(name, "dataset", name, dict(options or {}), dict(meta or {}))


def synthetic_record(name: str, params: Mapping, excitation: Mapping | None = None, noise: float = 0.0,
                     seed: int = 0, *, model: str = "present", noise_on: str = "both",
                     options: Mapping | None = None, meta: Mapping | None = None) -> Record:
    """A record simulated on the worker by :func:`bayes_bw.synthetic`.

    Parameters
    ----------
    name : str
    params : mapping
        The truth, ``name -> value`` of ``model``'s parameters.
    excitation : mapping, optional
        ``{"kind": "harmonic" | "swept" | "rail", **arguments}``, the arguments
        of :func:`~bayes_bw.harmonic`, :func:`~bayes_bw.swept_sine` or
        :func:`~bayes_bw.rail_unevenness`. Default ``harmonic()`` (x0 = 1, 3 Hz,
        200 Hz, 10 cycles).
    noise, seed, model, noise_on
        As in :func:`bayes_bw.synthetic` (Eq. 15 noise).
    options, meta
        See :class:`Record`.

    Examples
    --------
    >>> from bayes_bw import CANONICAL_TRUTH
    >>> rec = synthetic_record("canonical_0", CANONICAL_TRUTH, {"kind": "harmonic", "frequency": 3.0},
    ...                        noise=0.02, seed=5000)
    >>> rec.load().n_samples
    667
    """
    exc = {"kind": "harmonic"} if excitation is None else dict(excitation)
    if exc.get("kind", "harmonic") not in EXCITATIONS:
        raise ValueError(f"excitation kind must be one of {', '.join(EXCITATIONS)}, got {exc.get('kind')!r}")
    if not isinstance(params, Mapping):
        raise TypeError(f"params must be a mapping name -> value, got {type(params).__name__}")
    spec = {"model": str(model), "params": {k: float(v) for k, v in params.items()}, "excitation": exc,
            "noise": float(noise), "seed": seed if seed is None else int(seed), "noise_on": noise_on}
    return Record(name, "synthetic", spec, dict(options or {}), dict(meta or {}))


def synthetic_records(prefix: str, params: Mapping, excitation: Mapping | None = None, noise: float = 0.0,
                      seeds: Iterable[int] = (), *, model: str = "present", options: Mapping | None = None,
                      sample_seeds: Sequence[int] | None = None) -> list[Record]:
    """Replicates of one synthetic setting: record ``f"{prefix}_{i:04d}"`` has noise seed ``seeds[i]``.

    ``sample_seeds[i]`` (default ``i``) is the sampler seed of record i; ``meta`` holds ``{"i": i}``.
    """
    seeds = [int(s) for s in seeds]
    if sample_seeds is None:
        sample_seeds = list(range(len(seeds)))
    if len(sample_seeds) != len(seeds):
        raise ValueError(f"sample_seeds must have one entry per seed ({len(seeds)}), got {len(sample_seeds)}")
    out = []
    for i, (s, ss) in enumerate(zip(seeds, sample_seeds)):
        opts = dict(options or {})
        opts["seed"] = int(ss)
        out.append(synthetic_record(f"{prefix}_{i:04d}", params, excitation, noise, s, model=model,
                                    options=opts, meta={"i": i}))
    return out


def records_from_inputs(inputs: Iterable) -> list[Record]:
    """Records from CSV paths, folders (their ``*.csv``, sorted), bundled dataset names or :class:`Record` objects.

    Raises
    ------
    FileNotFoundError
        For an input that is neither an existing file or folder nor a bundled dataset.
    ValueError
        For two records of the same name, a folder without CSV files, a file that is not ``.csv``.
    """
    from ..datasets import list_datasets

    if isinstance(inputs, (str, Path, Record)):
        inputs = [inputs]
    out: list[Record] = []
    for item in inputs:
        if isinstance(item, Record):
            out.append(item)
            continue
        if not isinstance(item, (str, Path)):
            raise TypeError(f"inputs must be paths, dataset names or Records, got {type(item).__name__}")
        path = Path(item)
        if path.is_dir():
            csvs = sorted(p for p in path.glob("*.csv") if p.is_file())
            if not csvs:
                raise ValueError(f"input folder {str(path)!r} holds no .csv file")
            out.extend(csv_record(p) for p in csvs)
        elif path.is_file():
            if path.suffix.lower() != ".csv":
                raise ValueError(f"input {str(path)!r} is not a .csv file")
            out.append(csv_record(path))
        elif str(item) in list_datasets():
            out.append(dataset_record(str(item)))
        else:
            raise FileNotFoundError(f"input {str(item)!r} is neither a CSV file, a folder nor a bundled dataset "
                                    f"({', '.join(list_datasets())})")
    check_unique(out)
    return out


def check_unique(records: Sequence[Record]) -> None:
    seen: dict[str, Record] = {}
    for rec in records:
        if rec.name in seen:
            a, b = seen[rec.name], rec
            raise ValueError(f"two records are named {rec.name!r} ({a.kind} {a.source!r} and {b.kind} {b.source!r}); "
                             "record names must be unique (they name the run directories)")
        seen[rec.name] = rec
