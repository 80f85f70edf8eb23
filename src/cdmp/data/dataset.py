"""Reading an expert dataset lazily: shards open on first use, rows read on demand."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from cdmp.data.generate import DATASET_FORMAT
from cdmp.io import InputError
from cdmp.scenes import make_domain
from cdmp.types import Problem


class ExpertDataset:
    """A ``cdmp generate`` folder as a sequence of rows.

    ``ds[i]`` -> dict of numpy arrays for row ``i`` (``start (D,)``, ``goal (D,)``,
    ``trajectory (H, D)`` and the packed obstacles); ``ds.column("trajectory")`` -> all rows of
    one field, ``(N, ...)``; ``ds.problem(i)`` -> a :class:`Problem`.
    """

    def __init__(self, path: str | os.PathLike, require_complete: bool = True):
        self.path = Path(path)
        man = self.path / "manifest.json"
        if not man.exists():
            raise InputError(man, "no dataset manifest here (make one with `cdmp generate`)")
        try:
            self.manifest = json.loads(man.read_text())
        except json.JSONDecodeError as e:
            raise InputError(man, f"not valid JSON ({e.msg})") from None
        if self.manifest.get("format") != DATASET_FORMAT:
            raise InputError(
                man,
                f"unknown format tag {self.manifest.get('format')!r} (expected {DATASET_FORMAT!r})",
                field="format",
            )
        if require_complete and not self.manifest.get("complete"):
            raise InputError(
                man,
                "dataset is incomplete; rerun the same `cdmp generate` command to finish it",
                field="complete",
            )
        self.domain = make_domain(self.manifest["config"]["domain"])
        self.manifest_path = man
        self.files = [self.path / s["file"] for s in self.manifest["shards"]]
        self.files.sort()
        self._handles: dict[int, object] = {}
        self._sizes = []
        import h5py

        for f in self.files:
            if not f.exists():
                raise InputError(
                    f,
                    "shard listed in the manifest is missing; rerun the same "
                    "`cdmp generate` command to remake it",
                )
            with h5py.File(f, "r") as h:
                self._sizes.append(len(h["start"]))
        self._offsets = np.concatenate([[0], np.cumsum(self._sizes)]).astype(int)

    @property
    def robot_model(self) -> str | None:
        """The robot model the plans were made under (None where not recorded: disk2d, or a
        Panda dataset from before models were recorded, i.e. the legacy Panda)."""
        return self.manifest.get("robot_model")

    def check_robot_model(self) -> None:
        """Refuse a dataset made with another collision model than its domain's robot now."""
        from cdmp.robots import check_model

        check_model(self.robot_model, self.domain.robot(), self.manifest_path, "dataset")

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def _file(self, k: int):
        import h5py

        if k not in self._handles:
            self._handles[k] = h5py.File(self.files[k], "r")
        return self._handles[k]

    def _locate(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = int(np.searchsorted(self._offsets, i, side="right") - 1)
        return k, i - int(self._offsets[k])

    def keys(self) -> list[str]:
        return list(self._file(0).keys()) if self.files else []

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        k, j = self._locate(int(i))
        f = self._file(k)
        return {key: f[key][j] for key in f.keys()}

    def column(self, key: str) -> np.ndarray:
        """All rows of one field, concatenated over shards -> ``(N, ...)``."""
        return np.concatenate([self._file(k)[key][:] for k in range(len(self.files))], axis=0)

    def problem(self, i: int) -> Problem:
        row = self[i]
        return Problem(
            f"{self.manifest['config']['domain']}-row{i}",
            self.domain.unpack(row),
            row["start"],
            row["goal"],
        )

    def close(self) -> None:
        for h in self._handles.values():
            h.close()
        self._handles.clear()

    def __getstate__(self):  # picklable for DataLoader workers: handles reopen lazily
        d = dict(self.__dict__)
        d["_handles"] = {}
        return d
