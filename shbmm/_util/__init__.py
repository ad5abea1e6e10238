"""Shared plumbing: atomic writes and images (io), named seeding (rng), provenance (machine, git,
cache root), validation (one error form), figure writing and lazy re-exports."""
