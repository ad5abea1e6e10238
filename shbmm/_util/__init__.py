"""Shared plumbing (private): atomic writes, images and output checks (io), checked archives and
cache entry stores (store), named seeding (rng), provenance (machine, git, cache root, code
versions), validation (one error form), figure writing (plotting) and lazy re-exports (exports)."""
