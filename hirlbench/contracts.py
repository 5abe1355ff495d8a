"""``hirlbench.contracts``, the runtime contracts: an alias of :mod:`hirlbench.plugin.contracts`."""

import sys

from hirlbench.plugin import contracts as _contracts

sys.modules[__name__] = _contracts
