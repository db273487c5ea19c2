# Ray cluster launcher config for SplatLabel on AWS: a CPU head (driver, split, precompute, views,
# transients, extraction) and autoscaling spot GPU workers (g5.xlarge: 1x A10G, 4 vCPU) for chunk
# training.
#
#   ray get-auth-token --generate          # once: writes ~/.ray/auth_token (token auth, below)
#   ray up cluster.yaml                    # start the head; GPU workers come and go with demand
#   ray dashboard cluster.yaml             # SSH port-forward of the dashboard to localhost:8265
#   RAY_AUTH_MODE=token ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#       python jobs/label_sequence.py --sequence s3://BUCKET/kitti/sequences/00 \
#       --out s3://BUCKET/splatlabel --train-gpus 1 \
#       --semantics segmenter --segmenter-model s3://BUCKET/models/deeplab_cityscapes.tflite
#   ray down cluster.yaml
#
# --train-gpus 1 matters here: the head has no GPU and workers start on demand, so the job cannot
# infer from the cluster at start that training tasks should ask for one.
# The store must be S3 (or a file system every node mounts): a reclaimed spot worker takes its
# disk with it. Training copies a checkpoint into the store (the first, then one per
# --checkpoint-upload-s, 300 s), and the retry of a preempted chunk on another GPU worker resumes
# from it. See docs/PIPELINE.md for the store layout, checkpoints, resuming and metrics.

cluster_name: splatlabel

max_workers: 8  # GPU workers at most (one chunk trains per GPU)
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b,us-west-2c
  cache_stopped_nodes: false  # spot workers are terminated, not stopped

auth:
  ssh_user: ubuntu

available_node_types:
  ray.head.default:
    resources: {"CPU": 8, "GPU": 0}
    node_config:
      InstanceType: m5.2xlarge
      ImageId: ami-0a2363a9cff180a64  # an Ubuntu 22.04 GPU (Deep Learning Base) AMI: check the
      # current id for your region before `ray up` (AMI ids change with releases)
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 200
            VolumeType: gp3
  ray.worker.gpu:
    min_workers: 0
    max_workers: 8
    resources: {"CPU": 4, "GPU": 1}
    node_config:
      InstanceType: g5.xlarge
      ImageId: ami-0a2363a9cff180a64  # same AMI: NVIDIA driver and CUDA preinstalled
      InstanceMarketOptions:
        MarketType: spot  # a reclaimed worker is a lost task: Ray retries it (max_retries)
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
            VolumeType: gp3

head_node_type: ray.head.default

# Token authentication as Ray's docs describe for `ray up`: the locally generated token is
# mounted on every node and RAY_AUTH_MODE=token is set for every shell session there.
file_mounts: {
  "/home/ubuntu/.ray/auth_token": "~/.ray/auth_token",
  "/home/ubuntu/splatlabel": ".",
}

initialization_commands:
  - echo "export RAY_AUTH_MODE=token" >> ~/.bashrc

setup_commands:
  - python3 -m venv ~/venv && echo "source ~/venv/bin/activate" >> ~/.bashrc
  - ~/venv/bin/pip install -q --upgrade pip

head_setup_commands:
  # the head never trains: the CPU torch wheel is enough and much smaller
  - ~/venv/bin/pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
  - ~/venv/bin/pip install -q -e "/home/ubuntu/splatlabel[sam3]"

worker_setup_commands:
  # GPU workers: CUDA torch from PyPI and the gsplat rasterizer (the `gpu` extra)
  - ~/venv/bin/pip install -q torch==2.13.0
  - ~/venv/bin/pip install -q -e "/home/ubuntu/splatlabel[gpu,sam3]"

head_start_ray_commands:
  - ~/venv/bin/ray stop
  # the dashboard stays on the head's localhost: reach it through `ray dashboard` (SSH tunnel)
  - RAY_AUTH_MODE=token ~/venv/bin/ray start --head --port=6379 --metrics-export-port=8080 --autoscaling-config=~/ray_bootstrap_config.yaml
    --object-manager-port=8076

worker_start_ray_commands:
  - ~/venv/bin/ray stop
  - RAY_AUTH_MODE=token ~/venv/bin/ray start --address=$RAY_HEAD_IP:6379
    --metrics-export-port=8080 --object-manager-port=8076
