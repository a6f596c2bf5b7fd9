"""Many posteriors at once: a task farm on dask.distributed, one task per record.

:func:`run_batch` runs the two-stage estimate, the posterior or both (``fit``)
over many records -- CSV files, bundled datasets, or synthetic records of a
study (:func:`synthetic_records`) -- on a local cluster by default or on an
existing dask scheduler (``scheduler="tcp://host:8786"``, or a ``client`` of
any dask cluster, e.g. dask-jobqueue's SLURM/PBS clusters). Each record writes
its own run directory ``OUT/NAME`` exactly once, a batch run again skips the
records already complete, and a failing record does not stop the others
(:mod:`bayes_bw.batch.runner`). ``OUT/batch.csv`` and ``OUT/batch.json`` hold
one row per record (:mod:`bayes_bw.batch.table`), ``OUT/batch.html`` the table,
the parameters against frequency and amplitude and links to each record's
report (:mod:`bayes_bw.batch.report`).

The command line is ``bayes-bw batch INPUTS... -o OUT``.

Examples
--------
>>> from bayes_bw import CANONICAL_TRUTH
>>> from bayes_bw.batch import run_batch, synthetic_records
>>> recs = synthetic_records("canonical", CANONICAL_TRUTH, {"kind": "harmonic", "frequency": 3.0},
...                          noise=0.02, seeds=range(5000, 5010))
>>> res = run_batch(recs, "study", mode="sample", workers=2, report=False,
...                 analyses={"coverage": {"levels": [0.5, 0.9]}})            # doctest: +SKIP
>>> sum(r["analysis"]["coverage"]["hits"]["0.9"]["n"] for r in res.rows)      # doctest: +SKIP
"""

from .records import Record, csv_record, dataset_record, records_from_inputs, synthetic_record, synthetic_records
from .report import write_batch_report
from .runner import BatchResult, read_marker, run_batch
from .table import read_table, write_table

__all__ = [
    "run_batch",
    "BatchResult",
    "Record",
    "csv_record",
    "dataset_record",
    "synthetic_record",
    "synthetic_records",
    "records_from_inputs",
    "read_table",
    "write_table",
    "write_batch_report",
    "read_marker",
]
