# YOLOv8n with C2f-Faster blocks and SE attention (configs/models/yolov8-faster-se.yaml), on the
# default experiment's schedule.
base: default.yaml
model: yolov8-faster-se.yaml
