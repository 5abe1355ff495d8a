"""``python -m hirlbench.cli``."""

from hirlbench.cli import main

main()
