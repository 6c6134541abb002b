"""Design tools for a measurement system: sensitivity, coverage, target count, budgets."""
