# spinscope server image: the API + dashboard, the workers and the trained models.
FROM node:20-slim AS web
WORKDIR /web
COPY frontend/package.json frontend/package-lock.json ./
RUN npm ci --no-audit --no-fund

FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY backend ./backend
COPY models ./models
COPY frontend ./frontend
COPY --from=web /web/node_modules ./frontend/node_modules
# Editable, so models/spinscope and frontend/ resolve inside /app.
RUN pip install --no-cache-dir -e '.[cameras,cluster]'
ENV SPINSCOPE_DATA=/data
VOLUME /data
EXPOSE 8000
CMD ["spinscope", "serve", "--host", "0.0.0.0", "--port", "8000"]
