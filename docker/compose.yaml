# docker compose -f docker/compose.yaml up -d
services:
  recal:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: recal:latest
    ports:
      - "8080:8080"
    volumes:
      - recal-data:/var/lib/recal
    environment:
      RECAL_LOG: info
    restart: unless-stopped
    stop_grace_period: 30s

volumes:
  recal-data:
