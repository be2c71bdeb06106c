"""Working with experiments: logs, synthetic logs with a known truth, identification, prediction and discovery."""
