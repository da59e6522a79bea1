# One image for the three processes of the loop (converter-box, simulator-pc, system-pc).
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 RERUN_ANALYTICS=0 XDG_CONFIG_HOME=/opt/rlsteer/xdg
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 can-utils iproute2 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/rlsteer
COPY pyproject.toml README.md ./
COPY simulator_pc simulator_pc
COPY bridge bridge
COPY system_pc system_pc
RUN pip install --no-cache-dir . && mkdir -p xdg/rerun && printf '[analytics]\nenabled = false\n' > xdg/rerun/config.toml
VOLUME ["/data"]
