# Override for a Linux host with SocketCAN: `docker compose -f docker-compose.yml -f docker-compose.socketcan.yml up`.
# All services share the host network (so zenoh and the hub stay on 127.0.0.1) and the CAN bus
# is the host's vcan0 (created by the one-shot `vcan` service) or a real can0.
services:
  vcan:
    image: rlsteer:latest
    privileged: true
    network_mode: host
    command: ["sh", "-c", "ip link show vcan0 || (ip link add dev vcan0 type vcan && ip link set up vcan0)"]
    restart: "no"
  converter-box:
    network_mode: host
    depends_on: [vcan]
    command: ["converter-box", "--host", "127.0.0.1", "--port", "54701", "--socketcan", "vcan0", "--log", "/data/recordings/can.log"]
  simulator-pc:
    network_mode: host
    environment:
      CAN_INTERFACE: socketcan
      CAN_CHANNEL: vcan0
    command: ["simulator-pc", "run", "--mode=lockstep", "--zenoh-listen=tcp/127.0.0.1:7447", "--json"]
  system-pc:
    network_mode: host
    environment:
      CAN_INTERFACE: socketcan
      CAN_CHANNEL: vcan0
    command: ["system-pc", "run", "--zenoh-connect=tcp/127.0.0.1:7447", "--knowledge=/data/knowledge/knowledge.db", "--json"]
