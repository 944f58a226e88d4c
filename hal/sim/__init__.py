"""SAPIEN-simulated stand-ins for every HAL device (needs the ``sim`` extra)."""
