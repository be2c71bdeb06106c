"""Working with experiments: logs, synthetic logs with a known truth, identification, prediction,
discovery, and the comparison with the baselines (CBT, PCC)."""
