"""Tests for deepfepe.features.cache: the HDF5 correspondence cache (atomic writer, checked reader)."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from deepfepe.features.cache import FIELDS, FORMAT_VERSION, CacheError, CacheWriter, CorrespondenceCache, PairRecord

N_MAX = 7
FEATURE_PARAMS = {"n_features": 2000, "ratio": 0.8, "max_matches": N_MAX, "sigma": 1.6}
ATTRS = {"features": "sift", "feature_params": FEATURE_PARAMS, "domain": "synth-kitti", "split": "test"}


def random_records(n_pairs: int, seed: int = 0) -> list[PairRecord]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_pairs):
        k = int(rng.integers(0, N_MAX + 1))  # valid entries first, then padding
        valid = np.arange(N_MAX) < k
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R *= np.sign(np.linalg.det(R))
        K = np.array([[rng.uniform(100, 300), 0, rng.uniform(50, 200)], [0, rng.uniform(100, 300), rng.uniform(30, 90)], [0, 0, 1]])
        out.append(PairRecord(
            pts1=(rng.uniform(0, 400, (N_MAX, 2)) * valid[:, None]).astype(np.float32),
            pts2=(rng.uniform(0, 400, (N_MAX, 2)) * valid[:, None]).astype(np.float32),
            score=(rng.uniform(0, 1, N_MAX) * valid).astype(np.float32),
            valid=valid,
            n_matches=k + int(rng.integers(0, 50)),
            K1=K, K2=K * rng.uniform(0.9, 1.1),
            R=R, t=rng.normal(size=3),
            seq=f"{i // 4:02d}", frame1=i % 4, frame2=i % 4 + 1,
            image_size=(128, 416),
        ))
    return out


def write(path: Path, records: list[PairRecord], n_pairs: int | None = None) -> None:
    with CacheWriter(path, len(records) if n_pairs is None else n_pairs, N_MAX, ATTRS) as w:
        for r in records:
            w.add(r)


def expected_arrays(records: list[PairRecord]) -> dict[str, np.ndarray]:
    return {k: np.array([getattr(r, k) for r in records]) for k in FIELDS}


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def assert_same(got: dict[str, np.ndarray], exp: dict[str, np.ndarray]) -> None:
    assert set(got) == set(exp)
    for k in FIELDS:
        if k == "seq":
            assert list(got[k]) == list(exp[k]), k
        elif got[k].dtype == np.float32:
            np.testing.assert_array_equal(got[k], exp[k].astype(np.float32), err_msg=k)
        else:
            np.testing.assert_array_equal(got[k], exp[k], err_msg=k)


def test_round_trip_read_and_attrs(tmp_path):
    recs = random_records(11)
    path = tmp_path / "test.h5"
    write(path, recs)
    assert leftovers(tmp_path) == ["test.h5"]  # the temporary file was renamed into place
    with CorrespondenceCache(path) as c:
        assert len(c) == 11
        assert_same(c.read(), expected_arrays(recs))
        # Partial reads are the slices [start, stop).
        part = c.read(3, 8, fields=("pts1", "seq", "frame1"))
        assert set(part) == {"pts1", "seq", "frame1"}
        np.testing.assert_array_equal(part["pts1"], np.array([r.pts1 for r in recs[3:8]]))
        assert list(part["seq"]) == [r.seq for r in recs[3:8]]
        assert c.attrs["format_version"] == FORMAT_VERSION
        assert c.attrs["n_max"] == N_MAX
        assert c.attrs["features"] == "sift"
        assert c.attrs["domain"] == "synth-kitti"
        assert c.attrs["split"] == "test"
        assert json.loads(c.attrs["feature_params"]) == FEATURE_PARAMS
    # Reading is exact in the declared dtypes.
    with h5py.File(path, "r") as f:
        assert f["pts1"].dtype == np.float32 and f["R"].dtype == np.float64 and f["valid"].dtype == bool


def test_round_trip_across_write_buffer_chunks(tmp_path):
    """The writer buffers one 64-pair chunk at a time: 150 pairs (two full chunks and a partial
    one) read back exactly, in order."""
    recs = random_records(150, seed=5)
    path = tmp_path / "big.h5"
    write(path, recs)
    with CorrespondenceCache(path) as c:
        assert len(c) == 150
        assert_same(c.read(), expected_arrays(recs))


@pytest.mark.parametrize("batch_size", [1, 3, 4, 256])
def test_batches_cover_every_pair_once(tmp_path, batch_size):
    recs = random_records(11, seed=3)  # 11 is not divisible by 3 or 4
    path = tmp_path / "c.h5"
    write(path, recs)
    exp = expected_arrays(recs)
    with CorrespondenceCache(path) as c:
        batches = list(c.batches(batch_size))
    sizes = [len(b["seq"]) for b in batches]
    assert sizes == [min(batch_size, 11 - s) for s in range(0, 11, batch_size)]
    joined = {k: np.concatenate([b[k] for b in batches]) for k in FIELDS}
    assert_same(joined, exp)


def test_batches_with_field_subset(tmp_path):
    recs = random_records(5, seed=4)
    path = tmp_path / "c.h5"
    write(path, recs)
    with CorrespondenceCache(path) as c:
        bs = list(c.batches(2, fields=("valid", "n_matches")))
    assert all(set(b) == {"valid", "n_matches"} for b in bs)
    np.testing.assert_array_equal(np.concatenate([b["n_matches"] for b in bs]), [r.n_matches for r in recs])


def test_datasets_chunked_and_gzip_compressed(tmp_path):
    recs = random_records(70, seed=1)  # more than one 64-pair chunk
    path = tmp_path / "c.h5"
    write(path, recs)
    with h5py.File(path, "r") as f:
        for k in FIELDS:
            d = f[k]
            assert d.compression == "gzip", k
            assert d.chunks is not None, k
            assert d.chunks[0] == 64, k
            assert d.chunks[1:] == d.shape[1:], k
            assert d.shape[0] == 70, k


def test_fewer_pairs_than_announced_raises_and_leaves_nothing(tmp_path):
    recs = random_records(3)
    path = tmp_path / "c.h5"
    with pytest.raises(CacheError, match=r"wrote 3 of 5 pairs"):
        write(path, recs, n_pairs=5)
    assert leftovers(tmp_path) == []


def test_more_pairs_than_announced_raises(tmp_path):
    recs = random_records(3)
    path = tmp_path / "c.h5"
    with pytest.raises(IndexError):
        write(path, recs, n_pairs=2)
    assert leftovers(tmp_path) == []


def test_exception_in_block_keeps_existing_file(tmp_path):
    path = tmp_path / "c.h5"
    good = random_records(4, seed=7)
    write(path, good)
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with CacheWriter(path, 4, N_MAX, ATTRS) as w:
            w.add(random_records(1, seed=8)[0])
            raise RuntimeError("boom")
    assert leftovers(tmp_path) == ["c.h5"]  # no temporary file left
    assert path.read_bytes() == before
    with CorrespondenceCache(path) as c:
        assert_same(c.read(), expected_arrays(good))


def test_exception_in_block_without_existing_file(tmp_path):
    path = tmp_path / "sub" / "c.h5"
    with pytest.raises(KeyboardInterrupt):
        with CacheWriter(path, 2, N_MAX, ATTRS) as w:
            w.add(random_records(1)[0])
            raise KeyboardInterrupt
    assert leftovers(path.parent) == []


def test_truncated_file_gives_cache_error(tmp_path):
    path = tmp_path / "c.h5"
    write(path, random_records(70, seed=2))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CacheError) as ei:
        CorrespondenceCache(path).read()
    msg = str(ei.value)
    assert str(path) in msg
    assert "delete" in msg and "rebuild" in msg


def test_non_hdf5_file_gives_cache_error(tmp_path):
    path = tmp_path / "c.h5"
    path.write_text("this is not an HDF5 file\n" * 20)
    with pytest.raises(CacheError) as ei:
        CorrespondenceCache(path)
    msg = str(ei.value)
    assert str(path) in msg
    assert "delete" in msg and "rebuild" in msg


def test_missing_file_gives_cache_error(tmp_path):
    path = tmp_path / "nope.h5"
    with pytest.raises(CacheError) as ei:
        CorrespondenceCache(path)
    assert str(path) in str(ei.value)
    assert isinstance(ei.value, OSError)


def test_other_format_version_gives_cache_error(tmp_path):
    path = tmp_path / "c.h5"
    write(path, random_records(2))
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(CacheError) as ei:
        CorrespondenceCache(path)
    msg = str(ei.value)
    assert str(path) in msg
    assert f"format version {FORMAT_VERSION + 1}" in msg and f"expected {FORMAT_VERSION}" in msg


def test_missing_dataset_gives_cache_error(tmp_path):
    path = tmp_path / "c.h5"
    write(path, random_records(2))
    with h5py.File(path, "r+") as f:
        del f["score"]
    with pytest.raises(CacheError, match="score"):
        CorrespondenceCache(path)
