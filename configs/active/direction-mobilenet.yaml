# Direction (next-best-view) model for small CPUs: MobileNetV3-Large at 160 px (ONNX Runtime about
# 4x faster than ResNet-18 here). Give it ImageNet weights (--pretrained PATH, torchvision's
# mobilenet_v3_large-*.pth): from random weights it did not learn in 5 epochs at lr 1e-4 where
# ResNet-18 did (probably its BatchNorm momentum of 0.01: running statistics lag a short run).
# arch: mobilenet_v3_small or efficientnet_b0 are drop-in alternatives (576 / 1280 features).
task: direction
imgsz: 160
crop_scale: 3.0
label_scale_mm: 30.0
steps: 3

backbone:
  - [-1, 1, TorchvisionBackbone, {arch: mobilenet_v3_large, pretrained: null, frozen: false}]  # 0
head:
  - [-1, 1, GlobalAvgPool, []]                                  # 1 [B, 960]
  - [-1, 1, DirectionHead, {hidden: [256, 128], out_features: 9}]  # 2 [B, 9]
