"""The sampler's HDF5 backend: buffered writes, the problem fingerprint, resuming.

A chain is stored in emcee's ``HDFBackend`` format in group :data:`HDF5_GROUP`
with attributes of bayes_bw's: ``bayes_bw_problem`` (the JSON
fingerprint of the problem, :func:`problem_fingerprint`: a chain is resumed
only by the same problem), ``bayes_bw_start`` and ``bayes_bw_start_source``
(the walkers' initial positions and where they came from), ``bayes_bw_seed``
and ``bayes_bw_pilot`` (the pilot's proposal, so that a resumed chain runs
the same moves).
"""

from __future__ import annotations

import json
from pathlib import Path

import emcee
import numpy as np

from ._io import dumps_json
from ._staging import ensure_room

__all__ = ["HDF5_GROUP", "BufferedHDFBackend", "problem_fingerprint", "stored_problem", "open_backend",
           "record_start", "read_start", "read_seed", "record_pilot", "read_pilot"]

#: Name of the group emcee's HDF5 backend writes to.
HDF5_GROUP = "bayes_bw"


class BufferedHDFBackend(emcee.backends.HDFBackend):
    """emcee's ``HDFBackend``, writing the steps in batches.

    emcee's backend opens the file and rewrites the random state at every step,
    which costs about 4 ms per step on this kind of machine -- more than a
    compiled step of the canonical case. This subclass keeps the steps in
    memory and writes ``flush_every`` of them (with the random state after the
    last one) in one go, and before anything reads the file. The file always
    holds a consistent chain; :func:`bayes_bw.sampler.sample` flushes at every
    convergence check, on Ctrl-C and on any error, so an interrupted run loses
    no completed step (only a hard kill loses the steps since the last flush).
    The file format is emcee's: ``emcee.backends.HDFBackend(path, name="bayes_bw")``
    reads it.
    """

    def __init__(self, filename, name: str = HDF5_GROUP, flush_every: int = 100, **kwargs):
        super().__init__(filename, name=name, **kwargs)
        self.flush_every = int(flush_every)
        self._buffer: list = []

    def save_step(self, state, accepted):
        if state.blobs is not None:
            raise ValueError("BufferedHDFBackend does not store blobs")
        self._buffer.append((np.array(state.coords, dtype=float), np.array(state.log_prob, dtype=float),
                             np.array(accepted, dtype=bool), state.random_state))
        if len(self._buffer) >= self.flush_every:
            self.flush()

    def flush(self):
        """Write the buffered steps."""
        if not self._buffer:
            return
        n = len(self._buffer)
        shape = self._buffer[0][0].shape
        # chain + log_prob, twice for chunk slack, plus room for HDF5's metadata
        ensure_room(self.filename, 2 * n * shape[0] * (shape[1] + 1) * 8 + 262144, f"the next {n} steps of the chain")
        buf, self._buffer = self._buffer, []
        with self.open("a") as f:
            g = f[self.name]
            it = int(g.attrs["iteration"])
            if g["chain"].shape[0] < it + n:
                g["chain"].resize(it + n, axis=0)
                g["log_prob"].resize(it + n, axis=0)
            g["chain"][it : it + n] = np.stack([b[0] for b in buf])
            g["log_prob"][it : it + n] = np.stack([b[1] for b in buf])
            g["accepted"][:] += np.sum([b[2] for b in buf], axis=0)
            for i, v in enumerate(buf[-1][3]):
                g.attrs[f"random_state_{i}"] = v
            g.attrs["iteration"] = it + n

    def reset(self, nwalkers, ndim):
        self._buffer = []
        super().reset(nwalkers, ndim)

    def grow(self, ngrow, blobs):
        self.flush()
        super().grow(ngrow, blobs)

    def get_value(self, name, flat=False, thin=1, discard=0):
        self.flush()
        return super().get_value(name, flat=flat, thin=thin, discard=discard)

    @property
    def iteration(self):
        return super().iteration + len(self._buffer)

    @property
    def accepted(self):
        self.flush()
        return super().accepted

    @property
    def random_state(self):
        self.flush()
        return super().random_state


def problem_fingerprint(lp, n_walkers: int) -> dict:
    """The stored identity of a chain: the likelihood's :meth:`~bayes_bw.likelihood.Likelihood.fingerprint`
    and the ensemble size."""
    fp = lp.fingerprint()
    out = {k: fp[k] for k in ("model", "names") if k in fp}
    out["n_walkers"] = int(n_walkers)
    out.update(fp)
    return out


def check_backend_path(path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"backend must be an HDF5 file ending in .h5 or .hdf5, got {str(path)!r}")
    return path


def _not_ours(path: Path, why: str) -> ValueError:
    return ValueError(f"backend {str(path)!r} {why}; delete it or choose another file")


def _inspect(path: Path) -> tuple[bool, int, dict | None]:
    """``(ours, iteration, problem)`` of an existing file; ``ValueError`` for a corrupt or foreign one.

    Ours: an HDF5 file whose only content is the group :data:`HDF5_GROUP`
    (a file emcee or bayes_bw created). Anything else -- a truncated or
    corrupt file, an unrelated HDF5 file -- is refused instead of being
    written into.
    """
    import h5py

    if path.stat().st_size == 0:
        raise _not_ours(path, "is an empty file, not an HDF5 chain")
    try:
        if not h5py.is_hdf5(str(path)):
            raise _not_ours(path, "is not an HDF5 file")
        with h5py.File(str(path), "r") as f:
            keys = list(f.keys())
            if keys != [HDF5_GROUP]:
                raise _not_ours(path, f"is an HDF5 file of something else (it holds {', '.join(keys[:5]) or 'nothing'},"
                                      f" not only the group {HDF5_GROUP!r} of a bayes_bw chain)")
            g = f[HDF5_GROUP]
            it = int(g.attrs.get("iteration", 0))
            stored = g.attrs.get("bayes_bw_problem")
            if it > 0:
                g["chain"].shape, g["log_prob"].shape  # noqa: B018 -- the datasets must be readable
            problem = json.loads(stored) if stored is not None else None
    except ValueError:
        raise
    except (OSError, KeyError, TypeError, json.JSONDecodeError):
        raise _not_ours(path, "is corrupt or truncated (HDF5 cannot read it)") from None
    return True, it, problem


def stored_problem(path) -> dict | None:
    """The problem description of a chain stored at ``path``, or None (no file, or no step yet).

    A file that exists but is not a bayes_bw chain (corrupt, truncated, an
    unrelated HDF5 file) raises ``ValueError``.
    """
    path = check_backend_path(path)
    if not path.exists():
        return None
    if not path.is_file():
        raise _not_ours(path, "is not a regular file")
    _, it, problem = _inspect(path)
    if it == 0:
        return None
    return problem if problem is not None else {}


def open_backend(path, lp, n_walkers: int):
    """A :class:`BufferedHDFBackend` at ``path``; returns ``(backend, resumed)``.

    A file holding steps of the same problem is resumed; of another problem,
    a ``ValueError`` naming what differs; otherwise the file is reset and the
    problem's fingerprint written.
    """
    path = check_backend_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        stored_problem(path)  # refuses a corrupt or foreign file before emcee writes into it
    backend = BufferedHDFBackend(str(path), name=HDF5_GROUP)
    fp = problem_fingerprint(lp, n_walkers)
    if path.is_file() and backend.initialized and backend.iteration > 0:
        with backend.open() as f:
            stored = f[HDF5_GROUP].attrs.get("bayes_bw_problem")
        stored = json.loads(stored) if stored is not None else None
        if stored != fp:
            what = "unknown" if stored is None else ", ".join(k for k in fp if stored.get(k) != fp[k])
            raise ValueError(f"backend {str(path)!r} holds a chain of a different problem (differs in: {what}); "
                             "delete it or choose another file")
        return backend, True
    backend.reset(n_walkers, lp.ndim)
    with backend.open("a") as f:
        f[HDF5_GROUP].attrs["bayes_bw_problem"] = dumps_json(fp)
    return backend, False


def record_start(backend, positions: np.ndarray, source: str, seed: int | None = None) -> None:
    """Store the walkers' initial positions with the chain (the first step's predecessor), and the seed."""
    with backend.open("a") as f:
        f[HDF5_GROUP].attrs["bayes_bw_start"] = positions
        f[HDF5_GROUP].attrs["bayes_bw_start_source"] = source
        f[HDF5_GROUP].attrs["bayes_bw_seed"] = json.dumps(seed)


def read_seed(backend):
    """The seed the stored chain was started with (None: fresh entropy), or ``"unknown"`` (not recorded)."""
    with backend.open() as f:
        stored = f[HDF5_GROUP].attrs.get("bayes_bw_seed")
    return "unknown" if stored is None else json.loads(stored)


def record_pilot(backend, pilot: dict) -> None:
    """Store the pilot's proposal with the chain (:meth:`bayes_bw._independence.Pilot.to_dict`): a resumed
    chain runs the same moves."""
    with backend.open("a") as f:
        f[HDF5_GROUP].attrs["bayes_bw_pilot"] = dumps_json(pilot)


def read_pilot(backend):
    """The stored pilot's dict, ``None`` when the chain has none (its moves were given, or it was stored by an
    earlier version, which ran the ensemble moves alone); ``ValueError`` when the attribute is not JSON."""
    with backend.open() as f:
        stored = f[HDF5_GROUP].attrs.get("bayes_bw_pilot")
    if stored is None:
        return None
    try:
        return json.loads(stored)
    except (TypeError, ValueError):
        raise ValueError(f"backend {backend.filename!r}: the stored pilot is not valid JSON") from None


def read_start(backend) -> tuple[np.ndarray, str]:
    """``(positions, source)`` stored by :func:`record_start`."""
    with backend.open() as f:
        return np.array(f[HDF5_GROUP].attrs["bayes_bw_start"]), str(f[HDF5_GROUP].attrs["bayes_bw_start_source"])
