# One image for every bioimp service; the command picks the service (see compose.yaml):
#
#   docker build -t bioimp:0.1.0 .
#   docker run --rm bioimp:0.1.0 controller --connect tcp/router:7447
#
# Debian's Python 3.11 with its ROS 1 packages, so the same image also runs the Baxter
# gateway (rospy from Debian, as on the development machines: ./dev's .venv-ros).
FROM debian:bookworm-slim

# The zenoh-python version, pinned to match the eclipse/zenoh router image in compose.yaml.
ARG ZENOH_VERSION=1.10.2

RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      python3 python3-venv python3-rospy python3-sensor-msgs python3-std-msgs python3-genpy \
 && rm -rf /var/lib/apt/lists/*

RUN python3 -m venv --system-site-packages /opt/bioimp
ENV PATH=/opt/bioimp/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1

WORKDIR /opt/bioimp/src
COPY pyproject.toml README.md ./
COPY bioimp ./bioimp
COPY schemas ./schemas
COPY services ./services
COPY bench ./bench
RUN pip install --no-cache-dir "eclipse-zenoh==${ZENOH_VERSION}" . \
 && bioimp --help >/dev/null

RUN useradd --system --uid 10001 --home-dir /var/lib/bioimp --shell /usr/sbin/nologin bioimp \
 && mkdir -p /var/lib/bioimp /recordings \
 && chown bioimp:bioimp /var/lib/bioimp /recordings
USER bioimp
WORKDIR /var/lib/bioimp

ENTRYPOINT ["bioimp"]
CMD ["--help"]
