# fruitnet's defaults: the one place every default value is defined.
# Experiment YAMLs (configs/experiments/) state only what they change; every run saves its fully
# resolved config (runs/train/expN/config.yaml). Predictors, the validator, the exporter and the
# benchmark take their thresholds from here too. Read with fruitnet.config.defaults().

model:
  cfg: yolov8n.yaml     # a model YAML: a path or a name in configs/models/; a scale letter in
  scale: null           # the name (yolov8n.yaml = yolov8.yaml at scale n) unless scale is set
data: null              # a data YAML; null = the embedded synthetic orchard (400 / 100 at 320²)

train:                  # tuned for a short CPU schedule (Ultralytics: 100 epochs at 640²)
  epochs: 20
  batch: 16
  imgsz: 320
  device: cpu           # cpu | cuda | 0 | cuda:1
  workers: auto         # loader processes; auto = min(8, cores // 2): 1 on 2 cores
  threads: 0            # torch compute threads while training; 0 = the cores (fruitnet.device)
  seed: 0
  optimizer: SGD        # SGD (nesterov) | AdamW | Adam
  lr0: 0.01
  lrf: 0.01             # final lr = lr0 * lrf
  momentum: 0.937
  weight_decay: 0.0005
  nbs: 64               # nominal batch size: weight_decay is scaled by batch / nbs
  accumulate: false     # true: Ultralytics' gradient accumulation to nbs instead of the scaling
  warmup_epochs: 3.0
  warmup_min_iters: 0
  warmup_momentum: 0.8
  warmup_bias_lr: 0.1
  schedule: linear      # linear | cosine
  ema: true
  ema_decay: 0.9999
  ema_tau: 2000
  clip_grad: 10.0       # gradient norm clip; 0 = off
  amp: true             # mixed precision: fp16 on CUDA, bf16 autocast on CPUs with native bf16
                        # (AVX512-BF16/AMX; others train fp32 with a notice); false | bf16 | fp16
  channels_last: auto   # true | false | auto: time both formats once per machine and model, keep
                        # the faster (cached under $FRUITNET_HOME/probes)
  bn_momentum: null     # BatchNorm momentum while training; null keeps the model's (0.03)
  patience: 50          # epochs without a better fitness before an early stop; 0 = never
  val_conf: 0.001       # validation (mAP) thresholds, also the defaults of `fruitnet val`
  val_iou: 0.7
  max_det: 300
  val_every: 1
  project: runs/train
  name: null            # run folder name; null = exp, exp2, ...
  exist_ok: false
  plots: true
  loss: {}              # head loss gains, e.g. {box: 7.5, cls: 0.5, dfl: 1.5}
  mask_ratio: 4         # mask heads: training masks at 1/mask_ratio of the input (the prototypes')
  overlap_mask: false   # mask heads: true = one index map per image (Ultralytics' default; no
                        # overlapping masks), false = one mask per instance (amodal masks overlap)

augment:                # Ultralytics' defaults plus the papers' photometric set (0 = off)
  hsv_h: 0.015
  hsv_s: 0.7
  hsv_v: 0.4
  degrees: 0.0
  translate: 0.1
  scale: 0.5
  shear: 0.0
  fliplr: 0.5
  flipud: 0.0
  mosaic: 1.0
  close_mosaic: 10      # mosaic off for the last N epochs
  gaussian_noise: 0.0
  salt_pepper: 0.0
  blur: 0.0
  clahe: 0.0
  brightness_contrast: 0.0

predict:                # predictors (torch, ONNX Runtime), in-graph NMS of exports, benchmarks
  conf: 0.25
  iou: 0.7
  max_det: 300
