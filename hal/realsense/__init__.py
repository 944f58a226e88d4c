"""Intel RealSense D400-series depth cameras through pyrealsense2 (optional extra ``vtgrasp[realsense]``).

Importing this package imports no vendor library; :class:`hal.realsense.camera.RealSenseCamera` imports pyrealsense2 when it
connects.
"""
