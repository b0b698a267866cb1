"""Controllers of the five papers and the fuzzy-inference and graph tools they share (pure)."""
