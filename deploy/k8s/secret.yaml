# EXAMPLE ONLY: replace every REPLACE_ME before applying, or delete this file from
# kustomization.yaml and create the Secret another way (kubectl create secret, sealed-secrets,
# external-secrets). As shipped the token text is refused at start-up (REPLACE_ME is shorter
# than the 16 characters a token needs), so unedited api pods fail instead of running with a
# published token.
apiVersion: v1
kind: Secret
metadata:
  name: shoal-secrets
  namespace: shoal
  labels:
    app.kubernetes.io/part-of: shoal
type: Opaque
stringData:
  # Postgres is expected as the Service `postgres`, with a database and user for Shoal.
  SHOAL_DATABASE_URL: postgres://shoal:REPLACE_ME@postgres:5432/shoal
  # The token file's text (README, "Team access"):
  #   user  token (16+ characters, e.g. `openssl rand -hex 16`)  [admin] [limit=value ...]
  SHOAL_AUTH_TOKENS_TEXT: |
    *      max_active=4 max_queued=2
    admin  REPLACE_ME  admin
