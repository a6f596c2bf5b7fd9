"""The task farm: one dask.distributed task per record, each writing its own run directory.

How a record's result gets onto disk exactly once
-------------------------------------------------
A task writes everything into a fresh staging folder
``OUT/.staging/NAME.<attempt id>``; the last file it writes there is the marker
``batch_record.json`` (atomically: temporary file, then rename), which lists
every other file with its size and SHA-256, the record's fingerprint (its
spec and the batch settings) and its table row. The staging folder is then
renamed to ``OUT/NAME`` in one ``rename``. A worker killed at any point leaves
at most an orphaned staging folder (removed at the end of the batch), never a
half-written ``OUT/NAME``; a task the scheduler reruns after a worker died
starts a new staging folder from scratch. If ``OUT/NAME`` already holds a
complete run of the same fingerprint when a task finishes (two attempts of
one record racing), the later attempt discards its own folder.

A run directory is *complete* when its marker passes :func:`read_marker`,
which treats the marker as untrusted input: it must be a regular file of
bounded size holding a JSON object of the expected format, name and
fingerprint, whose listed files are plain names of regular files in the
folder with the recorded size and hash. Complete records are skipped when a
batch is run again (resume); anything else in ``OUT/NAME`` is replaced.

A record that raises is a ``failed`` row with the reason and no run
directory, and is tried again by the next run of the batch; it does not stop
the others.

Threads
-------
Each task runs with ``threads_per_task`` numba threads
(:func:`numba.set_num_threads` in the task); the local cluster's workers get
``NUMBA_NUM_THREADS`` and ``OMP_NUM_THREADS`` set to the same value and one
thread each, so ``n_workers x threads_per_task`` threads share the cores.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import os
import shutil
import stat
import sys
import time
import uuid
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .._io import write_text_atomic
from .._version import __version__
from .records import Record, records_from_inputs
from .table import TABLE_CSV, TABLE_JSON, clean_row, table_text, write_table

__all__ = ["BatchResult", "run_batch", "run_record", "read_marker", "MARKER", "STAGING"]

MARKER = "batch_record.json"
STAGING = ".staging"
MARKER_FORMAT = "bayes_bw batch record"
MODES = ("fit", "sample", "estimate")
STARTS = ("estimate", "clip")
_MAX_MARKER = 1 << 20
#: sample() keyword arguments a batch may set (JSON values).
SAMPLE_KEYS = ("priors", "constraints", "eps", "sigma0", "z0", "n_walkers", "seed", "max_steps", "check_every",
               "n_tau", "tau_rtol", "max_rhat", "min_ess", "log_likelihood", "posterior_predictive", "hdi_prob",
               "likelihood")
ESTIMATE_KEYS = ("m0", "n0", "form", "refine", "paper", "weights")


# --------------------------------------------------------------------------
# fingerprints and markers
# --------------------------------------------------------------------------
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fingerprint(record: Record, settings: Mapping) -> str:
    """SHA-256 of the record's spec (and CSV content), the batch settings and the bayes_bw version.

    The version is part of it so that a batch resumed after an upgrade reruns
    its records instead of mixing results of two versions in one table.
    """
    spec = record.spec()
    if record.kind == "csv":
        path = Path(record.source)
        side = path.with_suffix(".json")
        spec["content"] = [_sha256(path) if path.is_file() else None, _sha256(side) if side.is_file() else None]
    text = json.dumps({"record": spec, "settings": dict(settings), "bayes_bw": __version__}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def read_marker(run_dir, name: str, fp: str) -> dict | None:
    """The row of a complete run directory, or None (see the module notes; nothing in it is trusted)."""
    run_dir = Path(run_dir)
    try:
        if run_dir.is_symlink() or not run_dir.is_dir():
            return None
        marker = run_dir / MARKER
        st = os.lstat(marker)
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_MARKER:
            return None
        doc = json.loads(marker.read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != MARKER_FORMAT or doc.get("version") != 1:
        return None
    if doc.get("name") != name or doc.get("fingerprint") != fp:
        return None
    files = doc.get("files")
    if not isinstance(files, dict):
        return None
    for fname, info in files.items():
        if (not isinstance(fname, str) or not fname or "/" in fname or "\\" in fname or fname in (".", "..")
                or fname == MARKER or not isinstance(info, dict)):
            return None
        size, digest = info.get("size"), info.get("sha256")
        if not isinstance(size, int) or not isinstance(digest, str):
            return None
        try:
            fst = os.lstat(run_dir / fname)
            if not stat.S_ISREG(fst.st_mode) or fst.st_size != size or _sha256(run_dir / fname) != digest:
                return None
        except OSError:
            return None
    try:
        row = clean_row(doc.get("row"))
    except ValueError:
        return None
    if row["name"] != name or row["status"] == "failed":
        return None
    row["attempt"] = doc.get("attempt") if isinstance(doc.get("attempt"), str) else ""
    return row


def _write_marker(staging: Path, name: str, fp: str, attempt: str, row: dict) -> None:
    files = {}
    for p in sorted(staging.iterdir()):
        if p.name == MARKER or not p.is_file() or p.name.startswith("."):
            continue
        files[p.name] = {"size": p.stat().st_size, "sha256": _sha256(p)}
    doc = {"format": MARKER_FORMAT, "version": 1, "name": name, "fingerprint": fp, "attempt": attempt,
           "files": files, "row": row}
    write_text_atomic(staging / MARKER, json.dumps(doc, indent=1, allow_nan=False) + "\n")


def _remove(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)
    elif path.exists():
        shutil.rmtree(path, ignore_errors=True)


def _publish(staging: Path, final: Path, name: str, fp: str, attempt: str) -> dict | None:
    """Rename ``staging`` onto ``final``; None if we did, the winner's row if another attempt did."""
    for _ in range(10):
        try:
            os.rename(staging, final)  # atomic; fails if final is a non-empty folder or a file
            return None
        except FileNotFoundError:
            if not staging.exists():
                raise
            final.parent.mkdir(parents=True, exist_ok=True)
        except OSError:
            existing = read_marker(final, name, fp)
            if existing is not None:  # another attempt of this record finished first
                _remove(staging)
                return existing
            aside = staging.parent / f"{name}.stale.{attempt}"
            try:
                os.rename(final, aside)
            except FileNotFoundError:
                continue
            _remove(aside)
    raise OSError(f"could not move {str(staging)!r} to {str(final)!r}")


# --------------------------------------------------------------------------
# the task
# --------------------------------------------------------------------------
def _harmonic_info(data) -> tuple[float | None, float | None]:
    exc = (data.provenance or {}).get("excitation") or {}
    freq = exc.get("frequency") if exc.get("kind") == "harmonic" else data.fundamental
    amp = exc.get("amplitude") if exc.get("kind") == "harmonic" else None
    f = float(freq) if isinstance(freq, (int, float)) else None
    a = float(amp) if isinstance(amp, (int, float)) else None
    return f, a


def _finite(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _base_row(record: Record, settings: Mapping) -> dict:
    return {"name": record.name, "status": "failed", "reason": "", "mode": settings["mode"], "steps": None,
            "walkers": None, "draws": None, "wall_s": None, "ess_bulk_min": None, "r_hat_max": None,
            "hdi_prob": None, "E_z": None,
            "E_z_estimate": None, "frequency": None, "amplitude": None, "noise": None, "start": "",
            "run_dir": "", "report": "", "params": {}, "truth": None, "analysis": {}, "meta": dict(record.meta),
            "attempt": "", "skipped": False}


def _one_line(text) -> str:
    return " ".join(str(text).split())[:2000]


def _clipped_start(data, model, priors: Mapping, estimate_options: Mapping):
    """The two-stage estimate moved just inside the prior box (``start="clip"``); ``("prior", False)`` if it failed."""
    from ..estimate import estimate

    est = estimate(data, model, **estimate_options)
    if not est.converged or est.params is None:
        return "prior", False
    p = dict(est.params.to_dict())
    clipped = False
    for k, spec in priors.items():
        if k not in p:
            continue
        lo, hi = float(spec[0]), float(spec[1])  # (low, high) or (low, high, kind)
        pad = 1e-3 * (hi - lo)
        v = min(max(float(p[k]), lo + pad), hi - pad)
        clipped |= v != float(p[k])
        p[k] = v
    return (p if clipped else est), clipped


def _compute(record: Record, settings: Mapping, staging: Path, row: dict) -> None:
    """Run the record's mode in ``staging`` and fill ``row`` (raises on failure)."""
    from ..data import relative_error_Ez
    from ..exceptions import ConvergenceWarning
    from .studies import ANALYSES, truth_vector

    data = record.load()
    row["frequency"], row["amplitude"] = _harmonic_info(data)
    if data.truth:
        row["noise"] = _finite(data.truth.get("eps"))
    if record.kind == "synthetic":
        data.to_csv(staging / "data.csv")
    model = settings["model"]
    est_opts = dict(settings["estimate"])
    if settings["mode"] == "estimate":
        from ..estimate import estimate
        from ..sampler import _json_default

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            est = estimate(data, model, **est_opts)
        write_text_atomic(staging / "estimate.json", json.dumps(est.to_dict(), indent=2, default=_json_default) + "\n")
        row["status"] = "converged" if est.converged else "not converged"
        row["reason"] = "" if est.converged else _one_line(est.message)
        std = est.std if isinstance(est.std, Mapping) else {}
        if est.params is not None:
            row["params"] = {k: {"mean": _finite(v), "sd": _finite(std.get(k)), "hdi_low": None, "hdi_high": None}
                             for k, v in est.params.items()}
        row["E_z"] = row["E_z_estimate"] = _finite(est.E_z)
        names = tuple(row["params"])
    else:
        from ..sampler import sample

        opts = dict(settings["sample"])
        opts.update(record.options)
        if isinstance(opts.get("priors"), Mapping):
            opts["priors"] = {k: tuple(v) for k, v in opts["priors"].items()}
        clipped = False
        start = None
        if settings["start"] == "clip" and opts.get("priors"):
            start, clipped = _clipped_start(data, model, opts["priors"], est_opts)
        elif settings["mode"] == "fit":
            from ..estimate import estimate

            start = estimate(data, model, **est_opts)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            res = sample(data, model, start=start, estimate_options=est_opts or None, progress=False, **opts)
        summ = res.summary_dict()
        if settings.get("posterior", True):
            res.save(staging, plots=settings["plots"], estimate=settings["mode"] == "fit")
        else:  # a study that keeps only the numbers
            write_text_atomic(staging / "summary.json", json.dumps(summ, indent=2) + "\n")
        row["status"] = "converged" if res.converged else "not converged"
        row["reason"] = "" if res.converged else _one_line(res.message)
        row["steps"], row["walkers"], row["draws"] = int(res.n_steps), int(res.n_walkers), int(summ["n_draws"])
        row["start"] = "clipped estimate" if clipped else str(res.start_source)
        row["hdi_prob"] = _finite(summ["hdi_prob"])
        row["params"] = {k: {s: _finite(v[s]) for s in ("mean", "sd", "hdi_low", "hdi_high")}
                         for k, v in summ["params"].items()}
        ess = [_finite(v["ess_bulk"]) for v in summ["params"].values()]
        rhat = [_finite(v["r_hat"]) for v in summ["params"].values()]
        row["ess_bulk_min"] = min((e for e in ess if e is not None), default=None)
        row["r_hat_max"] = max((r for r in rhat if r is not None), default=None)
        mean = res.flat_samples().mean(axis=0)
        row["E_z"] = _finite(relative_error_Ez(data.z, res.log_posterior.simulate(mean[None, :])[0]))
        if res.estimate is not None and hasattr(res.estimate, "E_z"):
            row["E_z_estimate"] = _finite(res.estimate.E_z)
        names = tuple(res.names)
        for aname, aopts in settings["analyses"].items():
            row["analysis"][aname] = ANALYSES[aname](res, data, aopts, record.meta)
        if settings["report"] and settings.get("posterior", True):
            try:
                from ..report import write_report

                write_report(staging, data=data)
                row["report"] = f"{record.name}/report.html"
            except Exception as exc:  # the posterior is saved; say why the report is missing
                row["reason"] = _one_line(f"{row['reason']}; report not written: {type(exc).__name__}: {exc}"
                                          .lstrip("; "))
    true = truth_vector(names, data) if names else None
    if true is not None:
        row["truth"] = {k: float(v) for k, v in zip(names, true)}
    row["run_dir"] = record.name


@contextlib.contextmanager
def _numba_threads(n: int):
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        yield
        return
    old = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(old)


def run_record(record: Record, out: str, settings: Mapping, fp: str, threads: int = 1) -> dict:
    """The task of one record: its row; writes ``out/NAME`` exactly once (see the module notes).

    Never raises for a failure of the record itself (the row says ``failed``
    and why); raises only if the output folder cannot be written.
    """
    out = Path(out)
    final = out / record.name
    done = read_marker(final, record.name, fp)
    if done is not None:
        done["skipped"] = True
        return done
    attempt = uuid.uuid4().hex
    staging = out / STAGING / f"{record.name}.{attempt}"
    staging.mkdir(parents=True)
    row = _base_row(record, settings)
    row["attempt"] = attempt
    t0 = time.perf_counter()
    try:
        with _numba_threads(threads):
            _compute(record, settings, staging, row)
    except Exception as exc:
        _remove(staging)
        row.update(status="failed", reason=_one_line(f"{type(exc).__name__}: {exc}"), run_dir="", report="",
                   wall_s=time.perf_counter() - t0)
        return clean_row(row)
    row["wall_s"] = time.perf_counter() - t0
    _write_marker(staging, record.name, fp, attempt, row)
    winner = _publish(staging, final, record.name, fp, attempt)
    return winner if winner is not None else clean_row(row)


# --------------------------------------------------------------------------
# the batch
# --------------------------------------------------------------------------
@dataclass
class BatchResult:
    """Result of :func:`run_batch`.

    Attributes
    ----------
    directory : Path
    rows : list of dict
        One per record, in input order (see :mod:`bayes_bw.batch.table`).
    table_csv, table_json : Path
    report : Path or None
        ``batch.html``, when written.
    n_run, n_skipped, n_failed : int
        Records computed by this call, found complete, failed.
    wall_s : float
    """

    directory: Path
    rows: list
    table_csv: Path
    table_json: Path
    report: Path | None = None
    n_run: int = 0
    n_skipped: int = 0
    n_failed: int = 0
    wall_s: float = 0.0
    workers: int | None = None
    scheduler: str | None = None
    extra: dict = field(default_factory=dict)

    def row(self, name: str) -> dict:
        for r in self.rows:
            if r["name"] == name:
                return r
        raise KeyError(f"no record named {name!r} in the batch")

    def table(self) -> str:
        return table_text(self.rows)


def _check_options(name: str, opts, allowed) -> dict:
    if opts is None:
        return {}
    if not isinstance(opts, Mapping):
        raise TypeError(f"{name} must be a dict, got {type(opts).__name__}")
    bad = [k for k in opts if k not in allowed]
    if bad:
        raise ValueError(f"{name}: unknown option {bad[0]!r}; expected some of {', '.join(allowed)}")
    try:
        return json.loads(json.dumps(dict(opts), allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must hold JSON values (numbers, strings, lists, dicts), got {opts!r}: {exc}") \
            from None


def _thread_env(threads: int) -> dict:
    t = str(threads)
    return {"NUMBA_NUM_THREADS": t, "OMP_NUM_THREADS": t, "OPENBLAS_NUM_THREADS": t, "MKL_NUM_THREADS": t}


@contextlib.contextmanager
def _spawn_env(env: Mapping):
    """Set ``env`` in this process while the local cluster spawns its workers, then restore it.

    The workers inherit it from their first instruction: numba reads
    ``NUMBA_NUM_THREADS`` when it is imported, which may happen before the
    nanny applies its ``env`` (a spawned worker first re-imports the caller's
    main module). Restored afterwards because a changed ``NUMBA_NUM_THREADS``
    in a process whose numba threads are running is an error at numba's next
    configuration reload.
    """
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _cleanup_staging(out: Path) -> None:
    root = out / STAGING
    if root.is_dir():
        for p in root.iterdir():
            _remove(p)
        with contextlib.suppress(OSError):
            root.rmdir()


def _settings(mode, model, workers, scheduler, client, threads_per_task, sample_options, estimate_options, start,
              plots, report, posterior, analyses) -> dict:
    """The batch's checked settings (each error names the argument); they enter every record's fingerprint."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if start not in STARTS:
        raise ValueError(f"start must be one of {', '.join(STARTS)}, got {start!r}")
    from ..models import get_model

    model = get_model(model).name
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ValueError(f"workers must be an integer >= 0, got {workers!r}")
    if isinstance(threads_per_task, bool) or not isinstance(threads_per_task, int) or threads_per_task < 1:
        raise ValueError(f"threads_per_task must be an integer >= 1, got {threads_per_task!r}")
    given = [n for n, v in (("workers", workers), ("scheduler", scheduler), ("client", client)) if v is not None]
    if len(given) > 1:
        raise ValueError(f"give at most one of workers, scheduler and client, got {' and '.join(given)}")
    from .studies import ANALYSES

    analyses = _check_options("analyses", analyses, tuple(ANALYSES))
    for k, v in analyses.items():
        if not isinstance(v, dict):
            raise TypeError(f"analyses[{k!r}] must be a dict of options, got {type(v).__name__}")
    if mode == "estimate" and analyses:
        raise ValueError("analyses need a posterior; mode 'estimate' has none")
    settings = {"mode": mode, "model": model, "sample": _check_options("sample_options", sample_options, SAMPLE_KEYS),
                "estimate": _check_options("estimate_options", estimate_options, ESTIMATE_KEYS), "start": start,
                "plots": bool(plots) and bool(posterior), "report": bool(report) and mode == "fit" and bool(posterior),
                "analyses": analyses}
    if not posterior:
        settings["posterior"] = False  # absent when True: fingerprints of earlier batches stay valid
    return settings


def _finished(records, out: Path, fps: dict) -> dict[str, dict]:
    """Rows of the records whose run directory is complete (a valid marker of the same fingerprint)."""
    rows: dict[str, dict] = {}
    for rec in records:
        done = read_marker(out / rec.name, rec.name, fps[rec.name])
        if done is not None:
            done["skipped"] = True
            rows[rec.name] = done
    return rows


def _records_and_out(inputs, out) -> tuple[list, Path]:
    """The records of ``inputs`` (each one's options checked) and the output folder (not a file)."""
    records = records_from_inputs(inputs)
    if not records:
        raise ValueError("inputs: no records given")
    for rec in records:
        _check_options(f"options of record {rec.name!r}", rec.options, SAMPLE_KEYS)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out {str(out)!r} exists and is not a directory")
    return records, out


def _records_bar(progress, total: int, initial: int):
    """A progress bar over records (on a terminal unless ``progress`` says otherwise)."""
    from tqdm.auto import tqdm

    show = progress if progress is not None else sys.stderr.isatty()
    return tqdm(total=total, initial=initial, desc="records", unit="rec", disable=not show, file=sys.stderr)


def _engine(todo: list, threads_per_task: int, workers, scheduler, client, worker_timeout):
    """``(dask client or None, objects to close, info)``: no dask for ``workers=0`` or nothing to do."""
    info: dict = {"workers": None, "scheduler": None}
    if todo and not (workers == 0 and scheduler is None and client is None):
        dask_client, own = _connect(len(todo), threads_per_task, workers, scheduler, client, worker_timeout, info)
        return dask_client, own, info
    if todo:
        info["workers"] = 0
    return None, [], info


def _result(out: Path, ordered: list, tables, n_skipped: int, info: dict, batch_report: bool) -> BatchResult:
    p_csv, p_json = tables
    res = BatchResult(directory=out, rows=ordered, table_csv=p_csv, table_json=p_json,
                      n_run=sum(not r.get("skipped") for r in ordered), n_skipped=n_skipped,
                      n_failed=sum(r["status"] == "failed" for r in ordered), workers=info["workers"],
                      scheduler=info["scheduler"])
    if batch_report:
        from .report import write_batch_report

        res.report = write_batch_report(out, ordered)
    return res


def run_batch(inputs: Iterable, out, *, mode: str = "fit", model: str = "present", workers: int | None = None,
              scheduler: str | None = None, client=None, threads_per_task: int = 1,
              sample_options: Mapping | None = None, estimate_options: Mapping | None = None,
              start: str = "estimate", plots: bool = True, report: bool = True, posterior: bool = True,
              analyses: Mapping | None = None, progress: bool | None = None,
              on_result: Callable[[dict], None] | None = None, batch_report: bool = True,
              worker_timeout: float = 60.0) -> BatchResult:
    """Run estimate / sample / fit over many records, one dask.distributed task per record.

    Parameters
    ----------
    inputs : iterable
        CSV paths, folders of CSV files, bundled dataset names, or
        :class:`~bayes_bw.batch.records.Record` objects (e.g. from
        :func:`~bayes_bw.batch.records.synthetic_records`).
    out : path
        Batch folder: ``OUT/NAME/`` per record, ``OUT/batch.csv``,
        ``OUT/batch.json`` and ``OUT/batch.html``. Must be reachable by every
        worker (a shared file system on a cluster).
    mode : {"fit", "sample", "estimate"}
        ``"fit"``: two-stage estimate, posterior started there, ``report.html``
        (as ``bayes-bw fit``); ``"sample"``: the posterior from
        :func:`~bayes_bw.sampler.sample`'s default start, no report (as
        ``bayes-bw sample``); ``"estimate"``: the two-stage estimate only
        (``estimate.json``).
    model : str
    workers : int, optional
        Workers of the local cluster (default: cores // threads_per_task, at
        most one per record). 0 runs the records one after another in this
        process, without dask.
    scheduler : str, optional
        Address of a running scheduler (``"tcp://host:8786"``) or the path of
        its scheduler file (``dask scheduler --scheduler-file FILE``), instead
        of a local cluster.
    client : distributed.Client, optional
        An existing client (e.g. of a dask-jobqueue cluster); not closed.
    threads_per_task : int
        Numba threads of each task.
    sample_options : mapping, optional
        Keyword arguments of :func:`bayes_bw.sampler.sample` (JSON values; see
        :data:`SAMPLE_KEYS`); a record's own ``options`` override them.
    estimate_options : mapping, optional
        Keyword arguments of :func:`bayes_bw.estimate.estimate` (``m0``, ``n0``, ...).
    start : {"estimate", "clip"}
        ``"clip"``: start the posterior from the two-stage estimate moved
        just inside the ``priors`` box (for studies whose prior is a box, SBC).
    plots, report : bool
        Write the PNG plots / each record's ``report.html`` (``"fit"`` only).
    posterior : bool
        Write the posterior's run directory (:meth:`~bayes_bw.sampler.PosteriorResult.save`:
        ``posterior.nc``, summaries, plots). False keeps only ``summary.json``
        (and the study analyses in the row): for studies of many records.
    analyses : mapping, optional
        ``name -> options`` of :data:`bayes_bw.batch.studies.ANALYSES`
        (``"coverage"``, ``"sbc"``), run in each record's task.
    progress : bool, optional
        tqdm bar over records (default: on when stderr is a terminal).
    on_result : callable, optional
        Called with each new row as it arrives (in this process).
    batch_report : bool
        Write ``OUT/batch.html`` (:func:`bayes_bw.batch.report.write_batch_report`).
    worker_timeout : float
        Seconds to wait for an existing ``scheduler`` to answer, and for its first worker.

    Returns
    -------
    BatchResult

    Notes
    -----
    Resumable and fault tolerant by construction: see the module notes.
    Complete records are skipped without contacting the workers; when every
    record is complete no cluster is started.

    Examples
    --------
    >>> from bayes_bw.batch import run_batch
    >>> res = run_batch(["table5_3hz", "table5_5hz", "table5_7hz"], "batch", workers=2)  # doctest: +SKIP
    >>> print(res.table())                                                             # doctest: +SKIP
    """
    t0 = time.perf_counter()
    settings = _settings(mode, model, workers, scheduler, client, threads_per_task, sample_options,
                         estimate_options, start, plots, report, posterior, analyses)
    records, out = _records_and_out(inputs, out)
    fps = {rec.name: fingerprint(rec, settings) for rec in records}
    rows = _finished(records, out, fps)
    todo = [rec for rec in records if rec.name not in rows]
    n_skipped = len(rows)
    dask_client, own, info = _engine(todo, threads_per_task, workers, scheduler, client, worker_timeout)
    bar = _records_bar(progress, len(records), n_skipped)

    def _arrive(row):
        rows[row["name"]] = row
        bar.update(1)
        if row["status"] == "failed":
            bar.set_postfix_str(f"{row['name']} failed", refresh=False)
        if on_result is not None:
            on_result(row)

    try:
        out.mkdir(parents=True, exist_ok=True)
        if dask_client is not None:
            _farm(dask_client, todo, out, settings, fps, threads_per_task, _arrive)
        else:
            for rec in todo:
                _arrive(run_record(rec, str(out), settings, fps[rec.name], threads_per_task))
    finally:  # whatever happened, the table holds every record that finished
        bar.close()
        for obj in own:
            with contextlib.suppress(Exception):
                obj.close()
        ordered = [rows[rec.name] for rec in records if rec.name in rows]
        tables = write_table(out, ordered)
    _cleanup_staging(out)
    res = _result(out, ordered, tables, n_skipped, info, batch_report)
    res.wall_s = time.perf_counter() - t0
    return res


def _connect(n_todo, threads, workers, scheduler, client, worker_timeout, info):
    """The dask client to use and the objects to close afterwards (ValueError if a scheduler does not answer)."""
    from distributed import Client, LocalCluster

    if client is not None:
        info["scheduler"] = str(getattr(getattr(client, "scheduler", None), "address", "") or "") or None
        return client, []
    if scheduler is not None:
        sched = str(scheduler)
        try:
            if not sched.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://", "ucx://")) \
                    and Path(sched).is_file():
                client = Client(scheduler_file=sched, timeout=worker_timeout)
            else:
                client = Client(sched, timeout=worker_timeout)
        except (OSError, TimeoutError) as exc:
            raise ValueError(f"scheduler {sched!r}: no scheduler answered within {worker_timeout:g} s "
                             f"({type(exc).__name__}: {_one_line(exc)}); give its address tcp://HOST:PORT "
                             "or its scheduler file") from None
        try:
            client.wait_for_workers(1, timeout=worker_timeout)
        except TimeoutError:
            client.close()
            raise ValueError(f"scheduler {sched!r}: no worker connected within {worker_timeout:g} s; "
                             "start some with `dask worker ADDRESS`") from None
        info["scheduler"] = sched
        return client, [client]
    n = workers if workers is not None else max(1, (os.cpu_count() or 1) // threads)
    n = max(1, min(n, n_todo))
    with _spawn_env(_thread_env(threads)), warnings.catch_warnings():
        # the scheduler's HTTP endpoint moves to a free port when 8787 is taken (another cluster): not news
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               env=_thread_env(threads), silence_logs=logging.ERROR)
    info["workers"] = n
    try:
        client = Client(cluster)
    except BaseException:
        cluster.close()
        raise
    return client, [client, cluster]


def _farm(client, todo, out, settings, fps, threads, arrive):
    """Submit one task per record and hand each row to ``arrive`` as it completes."""
    from distributed import as_completed

    by_key = {}
    futures = []
    for rec in todo:
        fut = client.submit(run_record, rec, str(out), settings, fps[rec.name], threads,
                            key=f"bayes-bw-batch-{rec.name}-{fps[rec.name][:16]}", pure=False)
        by_key[fut.key] = rec
        futures.append(fut)
    for fut in as_completed(futures):
        try:
            row = fut.result()
        except Exception as exc:  # the task itself died (e.g. its workers were killed too often)
            row = _base_row(by_key[fut.key], settings)
            row.update(reason=_one_line(f"{type(exc).__name__}: {exc}"))
            row = clean_row(row)
        # not complete before this batch: a rerun of the task (its first result lost with a dead worker)
        # finds the directory it wrote, but the record ran in this batch
        row["skipped"] = False
        arrive(row)
        fut.release()


#: Files a batch folder holds besides the run directories.
BATCH_FILES = (TABLE_CSV, TABLE_JSON, "batch.html", STAGING)
