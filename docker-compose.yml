# The two-PC loop: `docker compose up`. The service commands are the ones `rlsteer loop` runs
# (system_pc/loop.py builds the same argument lists) and the end-to-end tests exercise.
# Inside the compose network each service listens on its own service name (resolved to the
# container's own address; `--allow-remote` / `--zenoh-allow-remote` opt in), never 0.0.0.0.
#
# Overrides (see README): docker-compose.socketcan.yml for a host with vcan0/can0
# (network_mode: host and a one-shot privileged service creating vcan0), and
# docker-compose.v4l2.yml for a real framegrabber (devices: /dev/video0).

x-common: &common
  build: .
  image: rlsteer:latest
  volumes:
    - knowledge:/data/knowledge
    - recordings:/data/recordings
  environment:
    CAN_INTERFACE: remote
    CAN_CHANNEL: ws://converter-box:54701/
    CAN_ALLOW_REMOTE: "1"  # the hub is a compose service, reached by its name (network rule opt-in)
    CI: "1"  # rerun analytics off (the image also ships a disabled rerun/analytics.json)

services:
  converter-box:
    <<: *common
    command: ["converter-box", "--host", "converter-box", "--allow-remote", "--port", "54701", "--log", "/data/recordings/can.log"]

  simulator-pc:
    <<: *common
    depends_on: [converter-box]
    command:
      - simulator-pc
      - run
      - --mode=lockstep
      - --track=gentle
      - --vehicle=compact
      - --noise=svideo
      - --zenoh-listen=tcp/simulator-pc:7447
      - --zenoh-allow-remote
      - --rerun-save=/data/recordings/run.simulator.rrd
      - --rerun-recording-id=rlsteer-compose
      - --json

  system-pc:
    <<: *common
    depends_on: [simulator-pc]
    command:
      - system-pc
      - run
      - --video=zenoh
      - --zenoh-connect=tcp/simulator-pc:7447
      - --zenoh-allow-remote
      - --knowledge=/data/knowledge/knowledge.db
      - --max-actions=20000
      - --rerun-save=/data/recordings/run.system.rrd
      - --rerun-recording-id=rlsteer-compose
      - --json

volumes:
  knowledge:
  recordings:
