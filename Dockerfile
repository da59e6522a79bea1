# One image for the three processes of the loop (converter-box, simulator-pc, system-pc).
FROM python:3.11-slim
# rerun 0.41 reads its analytics switch from $XDG_CONFIG_HOME/rerun/analytics.json, and CI=1 turns
# analytics off as well (a viewer started inside the container included)
ENV PYTHONUNBUFFERED=1 CI=1 XDG_CONFIG_HOME=/opt/rlsteer/xdg
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 can-utils iproute2 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/rlsteer
COPY pyproject.toml README.md ./
COPY simulator_pc simulator_pc
COPY common common
COPY bridge bridge
COPY system_pc system_pc
RUN pip install --no-cache-dir . && mkdir -p xdg/rerun \
    && printf '{"analytics_enabled": false, "analytics_id": "rlsteer-analytics-disabled", "metadata": {}}\n' > xdg/rerun/analytics.json \
    && cd / && python -c "import system_pc.perception.candidates_kernels, system_pc.perception.fit_kernels, system_pc.perception.hypotheses_kernels, system_pc.perception.lane_model_kernels, system_pc.perception.statistics_kernels, system_pc.perception.track_kernels, system_pc.learning.situation_kernels, bridge.noise.line_pass, simulator_pc.camera_kernels"
# the last step compiles the numba kernels (perception's, the situation database's, the analog link's, the camera's) into the installed
# package's cache once, so a container's processes start without compiling them
VOLUME ["/data"]
