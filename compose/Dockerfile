# The MSTT image: planner-server and sim-client (build context: the repository root).
#   docker build -f compose/Dockerfile -t mstt:latest .
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MUJOCO_GL=egl

RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libegl1 libglfw3 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/mstt
COPY pyproject.toml README.md* ./
COPY shared ./shared
COPY planner_server ./planner_server
COPY sim_client ./sim_client
# for a much smaller image pass a CPU-only torch wheel index: --build-arg TORCH_INDEX=<index url>
ARG TORCH_INDEX=
# the role extras to install: all (planner + sims), server, sim or client (protocol + planner client only)
ARG EXTRAS=all
RUN if [ -n "$TORCH_INDEX" ]; then pip install --extra-index-url "$TORCH_INDEX" ".[$EXTRAS]"; else pip install ".[$EXTRAS]"; fi

COPY compose/config /etc/mstt
RUN useradd --create-home --uid 1000 mstt && mkdir -p /data && chown mstt /data
USER mstt

# the default command is the planner; compose overrides it per service
CMD ["planner-server", "--config", "/etc/mstt/server.json5"]
