"""Speed-against-error benchmarks (``pmastro bench ...``). Not imported by the core."""
