# The workers: take jobs from NATS JetStream and step the simulations. Their HTTP port serves
# /healthz, /readyz and /metrics only, so they have no Service.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: shoal-worker
  namespace: shoal
  labels:
    app.kubernetes.io/name: shoal
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: shoal
spec:
  # No `replicas`: the HorizontalPodAutoscaler below owns the count (2 at least). A fixed
  # number here would reset it, and stop running simulations, on every `kubectl apply`.
  selector:
    matchLabels:
      app.kubernetes.io/name: shoal
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: shoal
        app.kubernetes.io/component: worker
        app.kubernetes.io/part-of: shoal
    spec:
      securityContext:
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
              value: worker
            # Only the database URL: workers take no API request, so they need no tokens.
            - name: SHOAL_DATABASE_URL
              valueFrom:
                secretKeyRef:
                  name: shoal-secrets
                  key: SHOAL_DATABASE_URL
          envFrom:
            - configMapRef:
                name: shoal-config
          ports:
            - name: http
              containerPort: 8080
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          # The CPU request is what the autoscaler measures against. Simulation threads
          # default to the CPU limit (Rust's standard library reads the cgroup quota); set
          # SHOAL_WORKERS to override.
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
---
# Simulations are CPU-bound: more busy workers, more pods. Scale-down waits so that a short
# lull does not stop workers in the middle of their runs (a job its worker never acknowledged
# is handed to another after SHOAL_ACK_WAIT_S and run again).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: shoal-worker
  namespace: shoal
  labels:
    app.kubernetes.io/name: shoal
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: shoal
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: shoal-worker
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
