"""The plugin host: hook specifications, the plugin manager, the spec registry, the runtime
contracts plugins are written against, their parameters and the checkers (``hirlbench.testing``)."""
