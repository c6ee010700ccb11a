# One image for every role of the fleet: Zenoh router, emulator, companion, mission control.
#   make image                      (makes the base from Debian packages when nothing can be pulled)
#   docker build -f docker/Dockerfile --network host -t formation-companion:local .
#   docker build ... --build-arg BASE=IMAGE     any Debian-like image with python3 >= 3.11 + venv
ARG BASE=python:3.11-slim
FROM ${BASE}
LABEL org.opencontainers.image.title=formation-companion

# A venv: Debian's own Python refuses a system-wide pip install (PEP 668); python:3.11-slim
# does not mind either way. PIP_CERT, when the base sets it, is honoured by pip.
ENV VIRTUAL_ENV=/opt/venv PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python3 -m venv /opt/venv

WORKDIR /app
# Dependencies first, in their own layer: a source change rebuilds only the last two steps.
# EXTRAS: the optional dependency groups too (plot: mission control's figures).
ARG EXTRAS=plot
COPY pyproject.toml ./
RUN python -c "import subprocess, sys, tomllib; \
project = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
extras = [d for e in '${EXTRAS}'.split(',') if e for d in project['optional-dependencies'][e]]; \
subprocess.check_call([sys.executable, '-m', 'pip', 'install', '--quiet', *project['dependencies'], *extras])"
COPY README.md ./
COPY companion ./companion
COPY sim ./sim
COPY config ./config
# matplotlib (if installed) builds its font cache once here, not in every container; so does
# numba for the avoidance kernels (companion/kernels.py: ~4 s cold, ~0.3 s from its cache).
RUN pip install --quiet --no-deps . && companion --help >/dev/null && fleet-sim --help >/dev/null \
    && python -c "import importlib.util as u; u.find_spec('matplotlib') and __import__('matplotlib.font_manager')" \
    && python -c "import companion.kernels as k; k.warm_up()"

# Flight outputs (summary.json, flight.mcap) of `fleet-sim mission`; mount a folder here.
VOLUME /out
CMD ["companion", "--help"]
