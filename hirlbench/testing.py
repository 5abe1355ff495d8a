"""``hirlbench.testing``, the plugin checkers: an alias of :mod:`hirlbench.plugin.testing`."""

import sys

from hirlbench.plugin import testing as _testing

sys.modules[__name__] = _testing
