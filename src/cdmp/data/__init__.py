"""Expert datasets: writing (sharded, resumable) and reading (lazy)."""
