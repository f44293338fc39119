"""The reproduction study: in-process simulation, runs of the SSP, metrics, claims, report."""
