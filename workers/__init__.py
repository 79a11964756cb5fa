"""Execution: ``runner`` runs one (stage, shard) job; executors map jobs onto processes."""
from workers.executors import make_executor

__all__ = ["make_executor"]
