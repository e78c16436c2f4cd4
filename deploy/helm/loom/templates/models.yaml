{{- $models := include "loom.models" . | fromYaml -}}
{{- $fullname := include "loom.fullname" . -}}
{{- $secured := include "loom.secured" . -}}
{{- $solverIdentity := include "loom.solverIdentity" . -}}
{{- range $name, $m := $models }}
{{- $s := $m.settings }}
{{- $obj := printf "%s-%s" $fullname $m.key }}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: {{ $obj }}
  labels:
    {{- include "loom.labels" $ | nindent 4 }}
    app.kubernetes.io/component: model
    loom.dev/model: {{ $m.key }}
spec:
  replicas: {{ $m.replicas }}
  selector:
    matchLabels:
      {{- include "loom.selector" (list $ "model" $m.key) | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "loom.labels" $ | nindent 8 }}
        app.kubernetes.io/component: model
        loom.dev/model: {{ $m.key }}
      {{- with $s.podAnnotations }}
      annotations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
    spec:
      automountServiceAccountToken: false
      {{- with $.Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- toYaml $.Values.podSecurityContext | nindent 8 }}
      containers:
        - name: model
          image: {{ include "loom.image" $ | quote }}
          imagePullPolicy: {{ $.Values.image.pullPolicy }}
          command:
            - {{ $.Values.image.python }}
            - -m
            - loom.services.model_host
            - --model
            - {{ $m.run | quote }}
            - --name
            - {{ $name | quote }}
            - --options
            - {{ toJson $m.options | quote }}
            - --host
            - 0.0.0.0
            - --port
            - {{ $.Values.ports.model | quote }}
            - --health-port
            - {{ $.Values.ports.modelHealth | quote }}
            - --workers
            - {{ $s.workers | quote }}
            {{- if $secured }}
            - --tls-cert
            - /etc/loom/tls/tls.crt
            - --tls-key
            - /etc/loom/tls/tls.key
            - --tls-ca
            - /etc/loom/tls/ca.crt
            - --allow
            - {{ $solverIdentity | quote }}
            {{- else }}
            - --insecure
            {{- end }}
          env:
            {{- include "loom.env" $ | nindent 12 }}
            # the image's HEALTHCHECK asks this port (podman; Kubernetes uses the probes below)
            - name: LOOM_HEALTH_PORT
              value: {{ $.Values.ports.modelHealth | quote }}
            {{- with $s.env }}
            {{- toYaml . | nindent 12 }}
            {{- end }}
          ports:
            - name: grpc
              containerPort: {{ $.Values.ports.model }}
              protocol: TCP
            - name: health
              containerPort: {{ $.Values.ports.modelHealth }}
              protocol: TCP
          startupProbe:
            grpc:
              port: {{ $.Values.ports.modelHealth }}
            periodSeconds: 2
            failureThreshold: {{ max 1 (div (int $s.startupSeconds) 2) }}
          readinessProbe:
            grpc:
              port: {{ $.Values.ports.modelHealth }}
            periodSeconds: 5
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: {{ $.Values.ports.modelHealth }}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            {{- toYaml $s.resources | nindent 12 }}
          securityContext:
            {{- toYaml $.Values.securityContext | nindent 12 }}
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            {{- if $secured }}
            - name: tls
              mountPath: /etc/loom/tls
              readOnly: true
            {{- end }}
      volumes:
        - name: tmp
          emptyDir: {}
        {{- if $secured }}
        - name: tls
          secret:
            secretName: {{ include "loom.tlsSecret" (list $ $name) }}
            defaultMode: 0440
        {{- end }}
      {{- with $s.nodeSelector }}
      nodeSelector:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with $s.tolerations }}
      tolerations:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      {{- with $s.affinity }}
      affinity:
        {{- toYaml . | nindent 8 }}
      {{- end }}
---
apiVersion: v1
kind: Service
metadata:
  name: {{ $obj }}
  labels:
    {{- include "loom.labels" $ | nindent 4 }}
    app.kubernetes.io/component: model
    loom.dev/model: {{ $m.key }}
spec:
  {{- if gt (int $m.replicas) 1 }}
  # headless: the name resolves to every ready replica, and the solver spreads its calls over them with
  # gRPC's round_robin (dns:///); a ClusterIP would pin the solver's one HTTP/2 connection to one replica
  clusterIP: None
  {{- end }}
  selector:
    {{- include "loom.selector" (list $ "model" $m.key) | nindent 4 }}
  ports:
    - name: grpc
      port: {{ $.Values.ports.model }}
      targetPort: grpc
      protocol: TCP
      appProtocol: grpc
{{- if $.Values.podDisruptionBudget.enabled }}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: {{ $obj }}
  labels:
    {{- include "loom.labels" $ | nindent 4 }}
    app.kubernetes.io/component: model
    loom.dev/model: {{ $m.key }}
spec:
  maxUnavailable: {{ $.Values.podDisruptionBudget.maxUnavailable }}
  selector:
    matchLabels:
      {{- include "loom.selector" (list $ "model" $m.key) | nindent 6 }}
{{- end }}
{{- end }}
