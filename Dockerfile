# One image for every telesocial service; compose.yaml picks the service by command
# (`python -m services.<name>`).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# torch first, in its own layer, so a source change does not download it again.
# The CPU build: a plain PyPI torch is the multi-GB CUDA one. Keep the version
# equal to pyproject.toml's pin (tests/test_compose_file.py checks it).
ARG TORCH_VERSION=2.13.0
RUN pip install --no-cache-dir --extra-index-url https://download.pytorch.org/whl/cpu \
        "torch==${TORCH_VERSION}"

COPY pyproject.toml README.md* ./
COPY telesocial/ telesocial/
COPY schemas/ schemas/
COPY services/ services/
COPY evaluation/ evaluation/
# The trained policies the policy service starts with (models/README.md).
COPY models/ models/
RUN pip install --no-cache-dir --extra-index-url https://download.pytorch.org/whl/cpu . \
    && python -c "import torch, zenoh, telesocial, schemas, services, evaluation"

RUN useradd --create-home --uid 10001 telesocial \
    && mkdir -p /app/recordings \
    && chown telesocial /app/recordings
USER telesocial

CMD ["python", "-m", "telesocial.cli", "--help"]
