"""Frame sources behind one interface (:class:`capture.sources.base.FrameSource`).

One module per backend: ``webcam`` (OpenCV camera index), ``video_file``, ``image_folder``,
``rgbd`` (colour + 16-bit depth recordings), ``webrtc`` (an aiortc video track) and
``synthetic`` (the built-in puppet scene with ground truth). Import the backend you need.
"""
