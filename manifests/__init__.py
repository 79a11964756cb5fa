"""The manifest store: what is done, where its data is, and how a rerun resumes."""
from manifests.store import ManifestStore, ShardEntry

__all__ = ["ManifestStore", "ShardEntry"]
