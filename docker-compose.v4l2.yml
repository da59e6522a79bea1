# Override for a real framegrabber: the System-PC reads /dev/video0 instead of the zenoh channel.
# `docker compose -f docker-compose.yml -f docker-compose.v4l2.yml up --no-deps converter-box system-pc`
# (--no-deps: no simulator-pc, the frames come from the framegrabber)
services:
  system-pc:
    devices:
      - /dev/video0:/dev/video0
    command:
      - system-pc
      - run
      - --video=v4l2:///dev/video0?width=720&height=576&fps=25
      - --knowledge=/data/knowledge/knowledge.db
      - --json
