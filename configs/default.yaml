# Default training configuration of MGTNet (mgt train --config configs/default.yaml [key=value ...]).
# Every key is a field of mgt.training.train.TrainConfig (nested: mgt.model.ModelConfig, LossConfig, Augment);
# tests/test_config.py checks that this file equals the code defaults.
data: data/synth          # folder written by `mgt generate`
train_split: train
val_split: val
body_model: anny
model:
  blocks: 2               # cascaded graph transformation blocks (paper: 2)
  representation: dr      # dr | coords (coords = the "w/o DR" ablation)
  width: 16               # FeaSt channels (paper: 16)
  latent: 128             # bottleneck (paper: 128)
  heads: 8                # FeaSt heads
  ratios: [4, 4]          # down-sampling ratios (paper: [4, 4])
  norm: batch             # batch (paper) | instance | none
  residual: true          # blocks predict a change of the input DR
  image_channels: 3       # RGB
  afen_width: 8           # AFEN channels (paper: 3)
  feature_channels: 9     # AFEN output (paper: 9)
  out_init_scale: 0.01
  afen_stride: 1          # AFEN stem stride (2: its blocks run at half resolution)
  mask_input: false       # read the person mask (extra AFEN channel + per-vertex silhouette field)
loss:
  dr_weight: 1.0          # paper eq. 3
  vertex_weight: 0.01     # vertex term (cm^2) for DR models
  coords_vertex_weight: 1.0
  center_vertices: true   # vertex term without each mesh's centroid (the rebuild keeps the estimate's)
  laplacian_weight: 0.0   # uniform-Laplacian error (cm^2) of every block against the ground truth
  normal_weight: 2.0      # face-normal error (mean 1 - cos) of every block against the ground truth (0: off)
augment:                  # all off by default
  brightness: 0.0
  contrast: 0.0
  saturation: 0.0
  hue: 0.0
  crop_scale: 0.0
  shift: 0.0
  blur: 0.0               # Gaussian blur sigma px (max)
  noise: 0.0              # pixel noise std in [0, 1] units (max)
  jpeg: 0                 # lowest JPEG quality (0: off)
  mask_jitter: 0.0        # erode / dilate the mask by up to this many px
batch_size: 4             # per process
steps: 3000
lr: 0.001
lr_min_ratio: 0.05
warmup_steps: 100
weight_decay: 0.0
grad_clip: 1.0
val_every: 250
val_samples: 64
log_every: 10
seed: 0
num_workers: 0
threads: 0
gt_body_prob: 0.0         # share of training samples whose input body is the unclothed GT body (0: off)
init: ""                  # weights to start from (checkpoint or exported file, same model config): a fine-tune
