"""rinkflow: single-camera ice-hockey video → player motion and head-impact exposure data."""

__version__ = "0.1.0"
#: Bumped whenever a change alters pipeline outputs (part of every cache key and table row).
PIPELINE_VERSION = "0.10.0"
