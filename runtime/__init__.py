"""softdcs runtime: block graph, executor, simulated and live time, command line."""
