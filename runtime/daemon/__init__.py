"""The robot-side runtime daemon: config, the worker that owns the devices, the HTTP API, health, metrics, attempt logs."""
