# Amodal instance segmentation: yolov8n-seg-amodal (configs/models/yolov8-seg-amodal.yaml) predicts
# a visible and an amodal mask per fruit, trained on labels/ + labels_amodal/ of the embedded
# synthetic segmentation set, the default schedule. HarvestPipeline then reads the occlusion rate
# as 1 - |visible| / |amodal| from the network.
#   python tools/train.py configs/experiments/seg-amodal.yaml
base: default.yaml
model: yolov8n-seg-amodal.yaml
data: synthetic-seg
