"""Developer tools: ``hirlbench bench``, the speed benchmark."""
