# Settings shared by the api and worker Deployments. SHOAL_ROLE is not here: each Deployment
# sets its own. Secrets (database URL, tokens) are in secret.yaml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: shoal-config
  namespace: shoal
  labels:
    app.kubernetes.io/part-of: shoal
data:
  # NATS must run with JetStream enabled (nats-server >= 2.9, `-js`): the job queue is a
  # JetStream stream.
  SHOAL_NATS_URL: nats://nats:4222
  # Every interface of the pod; the probes and the Service use this port.
  SHOAL_BIND: 0.0.0.0:8080
  RUST_LOG: info
  # A job not acknowledged within this many seconds (its worker died) is handed to another
  # worker, at most SHOAL_MAX_DELIVERIES times in all.
  SHOAL_ACK_WAIT_S: "30"
  SHOAL_MAX_DELIVERIES: "3"
