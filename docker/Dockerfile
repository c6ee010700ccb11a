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
# EXTRAS: the optional dependency groups too (plot: mission control's figures). The build
# backend (build-system.requires) too, so the source step builds without a network.
ARG EXTRAS=plot
COPY pyproject.toml ./
RUN python -c "import subprocess, sys, tomllib; \
meta = tomllib.load(open('pyproject.toml', 'rb')); project = meta['project']; \
extras = [d for e in '${EXTRAS}'.split(',') if e for d in project['optional-dependencies'][e]]; \
subprocess.check_call([sys.executable, '-m', 'pip', 'install', '--quiet', *meta['build-system']['requires'], \
*project['dependencies'], *extras])"
COPY README.md ./
COPY companion ./companion
COPY sim ./sim
COPY config ./config
# One copy of the code, the installed one: numba keys its cache on the kernels' file path, so
# kernels warmed from /app/companion (the working directory is on `python -c`'s path) were never
# found by `companion run`, which imports site-packages, and five containers compiled them at
# once (kernels_ready_s ~17 s). matplotlib (if installed) builds its font cache once here, not
# in every container; numba compiles the avoidance kernels into the installed package's
# __pycache__ (companion/kernels.py: ~4 s cold, ~0.3 s from its cache), and a fresh process
# must then load every one from there, or the build fails. The cache is written as root, the
# user every service runs as: a user who cannot write there gets numba's per-user cache, cold.
RUN pip install --quiet --no-deps --no-build-isolation . && rm -rf companion sim build *.egg-info \
    && companion --help >/dev/null && fleet-sim --help >/dev/null \
    && python -c "import importlib.util as u; u.find_spec('matplotlib') and __import__('matplotlib.font_manager')" \
    && python -c "import companion.kernels as k; k.warm_up()" \
    && python -c "import companion.kernels as k; k.warm_up(); n = k.compiled(); \
assert n == 0, f'{n} kernels compiled again in a fresh process: numba cache not used ({k.__file__})'"

# Flight outputs (summary.json, flight.mcap) of `fleet-sim mission`; mount a folder here.
VOLUME /out
CMD ["companion", "--help"]
