# A host without an NVIDIA GPU: the same cell with the policy's GPU reservation dropped (the twin's scripted
# expert, and small checkpoints, run on the CPU). Needs Docker Compose 2.24.4 or newer (`!reset`).
#
#   docker compose -f deploy/compose.yaml -f deploy/compose.cpu.yaml up -d --build
services:
  policy:
    deploy: !reset {}
