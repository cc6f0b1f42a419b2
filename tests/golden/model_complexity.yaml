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
# YOLOv10 (Ultralytics 8.4.190 yolov10n/s.yaml, v10Detect): params of the training graph (both the
# one-to-many and one-to-one branches); gflops of the NMS-free inference graph (one-to-one branch
# only, what eval runs: thop on the model after v10Detect.fuse() dropped the one-to-many branch;
# with both branches thop gives 8.80 / 8.45 / 25.23 / 24.89).
- {config: yolov10.yaml, scale: n, nc: 80, params: 2775520, gflops: 6.90}
- {config: yolov10.yaml, scale: n, nc: 1, params: 2707430, gflops: 6.73}
- {config: yolov10.yaml, scale: s, nc: 80, params: 8128272, gflops: 21.98}
- {config: yolov10.yaml, scale: s, nc: 1, params: 8067126, gflops: 21.81}
# YOLOX 0.3.0 (Megvii; official yolox/models built as its exps do). gflops: thop (ultralytics-thop
# 2.2.3) on the official model. nano has none: its depth-wise graph is BatchNorm-heavy and
# fruitnet's counter (4 FLOPs per BatchNorm element, thop 8) gives 2.55 for thop's 2.63 (3 %).
- {config: yolox.yaml, scale: nano, nc: 80, params: 912159}
- {config: yolox.yaml, scale: nano, nc: 1, params: 896754}
- {config: yolox.yaml, scale: tiny, nc: 80, params: 5055855, gflops: 15.36}
- {config: yolox.yaml, scale: tiny, nc: 1, params: 5032866, gflops: 15.23}
- {config: yolox.yaml, scale: s, nc: 80, params: 8968255, gflops: 26.92}
- {config: yolox.yaml, scale: s, nc: 1, params: 8937682, gflops: 26.75}
# seed 001's YOLOX + C3k2 (no external oracle: fruitnet's own count, a regression guard)
- {config: yolox-c3k2.yaml, scale: nano, nc: 80, params: 1373407, gflops: 3.20}
- {config: yolox-c3k2.yaml, scale: s, nc: 80, params: 9800415, gflops: 26.03}
