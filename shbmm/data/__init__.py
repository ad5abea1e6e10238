"""Dataset adapters: every source becomes one image table (pandas), one row per image."""
