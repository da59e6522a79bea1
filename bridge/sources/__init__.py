"""Frame sources: one interface, the same `Frame` out, whatever delivers the pictures.

The System-PC reads frames through `FrameSource` so the same code runs on the simulator's zenoh
channel, on a real v4l2 framegrabber or camera, on a video file or folder of images, and on a
wire recording. The modules:

* `bridge.sources.base`: `FrameSource`, the interface, the counters every source keeps, the
  header synthesised for analog pictures, and `frame_to_jpeg`;
* `bridge.sources.zenoh`: `ZenohFrameSource`, the simulator's zenoh video channel;
* `bridge.sources.capture`: analog pictures through OpenCV: `V4l2FrameSource` (with
  `probe_v4l2_device`) and `FileFrameSource` (a video file or a folder of images);
* `bridge.sources.replay`: `RecordingFrameSource`, a wire recording replayed, and `RecordingTap`,
  which records what another source hands out;
* `bridge.sources.open`: `open_frame_source`, the source a URL names (the URL table is there).
"""
