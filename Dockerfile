# The hcbf image: one image for every service (perception, controller, safety, robot_bridge)
# and the tools (health, sim, bench). The sub-command is the container command:
#
#   docker build -t hcbf .
#   docker run --rm hcbf safety --print-config
#
# docker-compose.yml builds and runs it; see docs/deploy.md.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1

WORKDIR /src

# 1. Dependencies only, read from pyproject.toml (Python 3.11 has tomllib): this layer, the
#    slow one (pinocchio, proxsuite, zenoh, rerun, opencv wheels), is rebuilt only when
#    pyproject.toml changes, not on every source edit. The project itself cannot be installed
#    from pyproject.toml alone: setuptools package discovery needs the package directories.
COPY pyproject.toml ./
RUN python -c "import tomllib; deps = tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']; open('/tmp/requirements.txt', 'w').write('\n'.join(deps) + '\n')" \
 && pip install --no-cache-dir -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt

# 2. The project: exactly the packages pyproject.toml includes (shared*, services*, hcbf*) and
#    the README it names. Installed (not editable) into site-packages; the sources are removed.
COPY README.md ./
COPY shared ./shared
COPY services ./services
COPY hcbf ./hcbf
RUN pip install --no-cache-dir . \
 && cd / && rm -rf /src

# 3. Run as an unprivileged user. /data is the working directory: relative output paths
#    (out/...) land in the volume that docker-compose.yml mounts at /data/out.
WORKDIR /data
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin hcbf \
 && mkdir -p /data/out \
 && chown -R hcbf:hcbf /data
USER hcbf

ENTRYPOINT ["hcbf"]
CMD ["--help"]
