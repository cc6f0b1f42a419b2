# Direction (next-best-view) model of seed 000: ImageNet ResNet-50, frozen, GAP (2048-D) and three
# fully connected layers 2048 -> 512 -> 256 -> 9. Needs the ImageNet weights as a local file:
#   train_direction(data, "direction-resnet50.yaml", pretrained="resnet50-0676ba61.pth")
# (without them the frozen features are random and a warning says so). Nothing is downloaded.
task: direction
imgsz: 224
crop_scale: 3.0
label_scale_mm: 30.0
steps: 3

backbone:
  - [-1, 1, TorchvisionBackbone, {arch: resnet50, pretrained: null, frozen: true}]  # 0 [B,2048,7,7]
head:
  - [-1, 1, GlobalAvgPool, []]                                  # 1 [B, 2048]
  - [-1, 1, DirectionHead, {hidden: [512, 256], out_features: 9}]  # 2 [B, 9]
