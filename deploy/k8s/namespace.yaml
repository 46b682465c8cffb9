# Everything of Shoal lives in one namespace; NATS and Postgres are expected in it too, as
# Services named `nats` and `postgres` (see configmap.yaml and secret.yaml).
apiVersion: v1
kind: Namespace
metadata:
  name: shoal
  labels:
    app.kubernetes.io/part-of: shoal
