import pyarrow as pa

from human2afford.storage import Storage
from manifests import ManifestStore


def test_a_job_is_done_only_when_its_marker_and_data_exist(tmp_path):
    store = ManifestStore(str(tmp_path), Storage())
    entry = store.new_entry("mask", "shard1", "k1", 3, 2, 1, 0.5)
    assert store.entry("mask", "shard1", "k1") is None
    store.storage.write_table(entry.data_uri, pa.table({"x": [1, 2]}))
    store.storage.write_table(entry.rejects_uri, pa.table({"x": [3]}))
    assert store.entry("mask", "shard1", "k1") is None  # data without marker: not done
    store.mark_done(entry)
    assert store.entry("mask", "shard1", "k1") == entry
    store.storage.delete(entry.data_uri)
    assert store.entry("mask", "shard1", "k1") is None  # marker without data: redo


def test_an_unreadable_marker_means_redo(tmp_path):
    store = ManifestStore(str(tmp_path), Storage())
    store.storage.write_bytes(store.marker_uri("depth", "s", "k"), b"{half a json")
    assert store.entry("depth", "s", "k") is None


def test_finalize_removes_files_of_other_configs(tmp_path):
    store = ManifestStore(str(tmp_path), Storage())
    old = store.new_entry("dataset", "s", "old", 1, 1, 0, 0.1)
    new = store.new_entry("dataset", "s", "new", 1, 1, 0, 0.1)
    for e in (old, new):
        store.storage.write_table(e.data_uri, pa.table({"x": [1]}))
        store.storage.write_table(e.rejects_uri, pa.table({"x": [1]}))
        store.mark_done(e)
    store.finalize([new], {"clips": []})
    assert store.dataset_files() == [new.data_uri]
    assert store.read_run_index()["entries"][0]["key"] == "new"
