# One image for every role of the fleet: emulator, companion, bus router / mission control.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY companion ./companion
COPY sim ./sim
COPY config ./config
RUN pip install --no-cache-dir .
ENTRYPOINT []
