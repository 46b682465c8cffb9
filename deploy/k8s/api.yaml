# The API nodes: REST, WebSocket streams and the dashboard. Stateless (sessions live in
# Postgres, work goes through NATS), so they scale and roll freely.
#
# No session affinity: any API node relays any session's stream, so a WebSocket may land on
# any replica and a reconnect on another.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: shoal-api
  namespace: shoal
  labels:
    app.kubernetes.io/name: shoal
    app.kubernetes.io/component: api
    app.kubernetes.io/part-of: shoal
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: shoal
      app.kubernetes.io/component: api
  template:
    metadata:
      labels:
        app.kubernetes.io/name: shoal
        app.kubernetes.io/component: api
        app.kubernetes.io/part-of: shoal
    spec:
      securityContext:
        # 65532: the image's non-root user (distroless `nonroot`).
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: shoal
          image: ghcr.io/shoal-sim/shoal:0.1.0
          args: ["serve"]
          env:
            - name: SHOAL_ROLE
              value: api
          envFrom:
            - configMapRef:
                name: shoal-config
            # SHOAL_DATABASE_URL and SHOAL_AUTH_TOKENS_TEXT.
            - secretRef:
                name: shoal-secrets
          ports:
            - name: http
              containerPort: 8080
          # /readyz answers 503 while the node cannot take requests, and the Service then
          # sends it none.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 2
          # Alive: the process answers at all; a dependency outage must not restart it.
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              memory: 1Gi
          securityContext:
            # Assumes the api role writes no file (its state is in Postgres and NATS).
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
---
# Cluster-internal entry point; put an Ingress or a LoadBalancer in front of it. Both must
# pass WebSocket upgrades (/api/v1/sessions/{id}/stream) and allow long-lived connections.
apiVersion: v1
kind: Service
metadata:
  name: shoal-api
  namespace: shoal
  labels:
    app.kubernetes.io/name: shoal
    app.kubernetes.io/component: api
    app.kubernetes.io/part-of: shoal
spec:
  selector:
    app.kubernetes.io/name: shoal
    app.kubernetes.io/component: api
  ports:
    - name: http
      port: 80
      targetPort: http
