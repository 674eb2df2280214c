"""Crash-safe checkpoints: the on-disk format (manifest, checksums, npz) and the store that
writes atomically, keeps the last three and falls back past a damaged one."""
