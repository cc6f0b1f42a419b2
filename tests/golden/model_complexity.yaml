# Parameter and GFLOPs oracles: counts measured with Ultralytics 8.4.190 / yolov5 7.0.14 (unfused,
# 640x640); see docs/reference.md, "Parameter and GFLOPs oracles".
# gflops are thop-convention (2 x MACs over the whole model); fruitnet's flop_counter must be
# within 2 %.
- {config: yolov8.yaml, scale: n, nc: 80, params: 3157200, gflops: 8.86}
- {config: yolov8.yaml, scale: n, nc: 1, params: 3011043, gflops: 8.19}
- {config: yolov8.yaml, scale: n, nc: 2, params: 3011238, gflops: 8.19}
- {config: yolov8.yaml, scale: s, nc: 80, params: 11166560, gflops: 28.81}
- {config: yolov8.yaml, scale: s, nc: 1, params: 11135987, gflops: 28.64}
- {config: yolov5.yaml, scale: n, nc: 1, params: 1765270, gflops: 4.22}
- {config: yolov5.yaml, scale: n, nc: 80, params: 1872157, gflops: 4.56}
- {config: yolov5.yaml, scale: s, nc: 1, params: 7022326, gflops: 15.94}
- {config: yolov5.yaml, scale: s, nc: 80, params: 7235389, gflops: 16.62}
- {config: yolo11.yaml, scale: n, nc: 80, params: 2624080, gflops: 6.67}
- {config: yolo11.yaml, scale: n, nc: 1, params: 2590035, gflops: 6.50}
- {config: yolo12.yaml, scale: n, nc: 80, params: 2602288, gflops: 7.63}
- {config: yolo12.yaml, scale: n, nc: 1, params: 2568243, gflops: 7.46}
- {config: yolov8-faster.yaml, scale: n, nc: 80, params: 2452000, gflops: 7.09}
- {config: yolov8-faster.yaml, scale: n, nc: 1, params: 2305843, gflops: 6.43}
- {config: yolov8-faster.yaml, scale: s, nc: 80, params: 8345760}
# instance segmentation (Ultralytics 8.4.190 SegmentationModel, unfused)
- {config: yolov8-seg.yaml, scale: n, nc: 80, params: 3409968, gflops: 12.14}
- {config: yolov8-seg.yaml, scale: n, nc: 1, params: 3263811, gflops: 11.48}
- {config: yolov8-seg.yaml, scale: s, nc: 80, params: 11821056, gflops: 40.34}
- {config: yolov8-seg.yaml, scale: s, nc: 1, params: 11790483}
- {config: yolo11-seg.yaml, scale: n, nc: 80, params: 2876848, gflops: 9.96}
- {config: yolo11-seg.yaml, scale: n, nc: 1, params: 2842803, gflops: 9.79}
