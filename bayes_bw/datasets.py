"""The datasets bundled with bayes_bw, loaded by name.

Each bundled dataset is Eq. 15 synthetic data of the present model
(Eq. 6a--c) with a known truth: the Section 3.4 harmonic cases of Tables 2
and 3, harmonic records made with the Table 5 parameters at 3, 5 and 7 Hz, a
-30 dB/decade swept sine made with the Table 6 parameters (Section 4,
Fig. 12) and a random rail-unevenness record (Fig. 11). They are installed
with the package (``bayes_bw/datasets/NAME.csv`` + ``NAME.json``) and
regenerated bit for bit by ``data/make_datasets.py`` in the source tree; see
``data/README.md`` there for how each one is made.

Examples
--------
>>> from bayes_bw import list_datasets, load_dataset
>>> "harmonic_3hz_5pct" in list_datasets()
True
>>> data = load_dataset("harmonic_3hz_5pct")
>>> data.n_samples, data.truth["eps"]
(667, 0.05)
"""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path

from .data import Dataset, read_csv

__all__ = ["DEFAULT_DATASET", "list_datasets", "load_dataset", "dataset_path", "dataset_info"]

#: The dataset ``bayes-bw fit`` uses when no data file is given: the
#: canonical Section 3.4 case (3 Hz, 10 cycles at 200 Hz, 5 % noise).
DEFAULT_DATASET = "harmonic_3hz_5pct"

_FOLDER = "datasets"


def _folder():
    """The package data folder as an importlib.resources Traversable."""
    return resources.files("bayes_bw").joinpath(_FOLDER)


def _names() -> list[str]:
    folder = _folder()
    if not folder.is_dir():
        return []
    csvs = {e.name[:-4] for e in folder.iterdir() if e.name.endswith(".csv")}
    jsons = {e.name[:-5] for e in folder.iterdir() if e.name.endswith(".json")}
    return sorted(csvs & jsons, key=_natural_key)


def _natural_key(name: str):
    """Sort ``harmonic_3hz_2pct`` before ``harmonic_3hz_10pct``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def _check_name(name) -> str:
    if not isinstance(name, str):
        raise TypeError(f"name must be a str (a bundled dataset name), got {type(name).__name__}")
    names = _names()
    if name not in names:
        raise ValueError(f"unknown dataset {name!r}; available datasets: {', '.join(names) or '(none installed)'}")
    return name


def dataset_info(name: str) -> dict:
    """The JSON sidecar of a bundled dataset (truth, eps, seed, excitation, description).

    Parameters
    ----------
    name : str
        A name from :func:`list_datasets`.

    Returns
    -------
    dict
        The sidecar as written by :meth:`bayes_bw.data.Dataset.to_csv`.
    """
    name = _check_name(name)
    return json.loads(_folder().joinpath(f"{name}.json").read_text(encoding="utf-8"))


def list_datasets() -> dict[str, str]:
    """Names of the bundled datasets with a one-line description.

    Returns
    -------
    dict
        ``name -> description``, in natural order of the names (numbers by value).

    Examples
    --------
    >>> from bayes_bw import list_datasets
    >>> list_datasets()["table5_7hz"].startswith("Table 5 7 Hz parameters")
    True
    """
    return {n: dataset_info(n).get("provenance", {}).get("description", "") for n in _names()}


def dataset_path(name: str) -> Path:
    """Path of the CSV file of a bundled dataset (its sidecar ``.json`` sits next to it).

    Parameters
    ----------
    name : str
        A name from :func:`list_datasets`.

    Returns
    -------
    pathlib.Path
        The installed file (bayes_bw is installed on a file system: its
        compiled kernels keep a cache next to their source).

    Raises
    ------
    ValueError
        For an unknown name (the message lists the available ones).
    """
    name = _check_name(name)
    return Path(str(_folder().joinpath(f"{name}.csv")))


def load_dataset(name: str = DEFAULT_DATASET) -> Dataset:
    """Load a bundled dataset by name.

    Parameters
    ----------
    name : str
        A name from :func:`list_datasets`; default :data:`DEFAULT_DATASET`.

    Returns
    -------
    Dataset
        With columns ``t, x, z`` (noisy) and ``x_true, z_true`` (noise free),
        ``truth = {"model": "present", "params": {...}, "eps": eps}`` and the
        provenance (seed, excitation, description).

    Raises
    ------
    ValueError
        For an unknown name (the message lists the available ones).

    Examples
    --------
    >>> from bayes_bw import load_dataset
    >>> data = load_dataset("swept_sine_table6")
    >>> data.n_samples, data.provenance["excitation"]["kind"]
    (4000, 'swept_sine')
    """
    return read_csv(dataset_path(name))
