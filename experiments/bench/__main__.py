"""``python -m experiments.bench``: see the package docstring."""
from experiments.bench.cli import main

main()
