"""Logs of real vehicles in: a TOML map of where each model input and output lives in a
ROS 2 bag or another tool's MCAP, the readers of those logs, ROS frame and unit
conversions, and the per-channel time series the multi-rate estimator fits
(docs/ROS2_LOGS.md)."""
