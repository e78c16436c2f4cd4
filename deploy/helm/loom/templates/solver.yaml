{{- $fullname := include "loom.fullname" . -}}
{{- $secured := include "loom.secured" . -}}
{{- $identity := include "loom.solverIdentity" . -}}
{{- $s := .Values.solver -}}
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: {{ $fullname }}-solver
  labels:
    {{- include "loom.labels" . | nindent 4 }}
    app.kubernetes.io/component: solver
spec:
  # One writer: the journal takes one solver, so there is one replica, and an update stops the old pod before
  # the new one starts on the same volume.
  replicas: 1
  serviceName: {{ $fullname }}-solver-headless
  podManagementPolicy: OrderedReady
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      {{- include "loom.selector" (list . "solver") | nindent 6 }}
  template:
    metadata:
      labels:
        {{- include "loom.labels" . | nindent 8 }}
        app.kubernetes.io/component: solver
      annotations:
        # a new project file restarts the solver, which re-binds (and re-solves what changed)
        checksum/project: {{ include (print $.Template.BasePath "/configmap.yaml") . | sha256sum }}
        {{- with $s.podAnnotations }}
        {{- toYaml . | nindent 8 }}
        {{- end }}
    spec:
      automountServiceAccountToken: false
      {{- with .Values.imagePullSecrets }}
      imagePullSecrets:
        {{- toYaml . | nindent 8 }}
      {{- end }}
      securityContext:
        {{- toYaml .Values.podSecurityContext | nindent 8 }}
      containers:
        - name: solver
          image: {{ include "loom.image" . | quote }}
          imagePullPolicy: {{ .Values.image.pullPolicy }}
          command:
            - {{ .Values.image.python }}
            - -m
            - loom.services.solver
            - /etc/loom/project/project.yaml
            - --state-dir
            - /var/lib/loom
            - --host
            - 0.0.0.0
            - --port
            - {{ .Values.ports.solver | quote }}
            - --health-port
            - {{ .Values.ports.solverHealth | quote }}
            - --workers
            - {{ $s.workers | quote }}
            {{- if $secured }}
            - --token-port
            - {{ .Values.ports.token | quote }}
            - --tls-cert
            - /etc/loom/tls/tls.crt
            - --tls-key
            - /etc/loom/tls/tls.key
            - --tls-ca
            - /etc/loom/tls/ca.crt
            - --tokens
            - /etc/loom/tokens/tokens.json
            {{- else }}
            - --insecure
            {{- end }}
          env:
            {{- include "loom.env" . | nindent 12 }}
            # the image's HEALTHCHECK asks this port (podman; Kubernetes uses the probes below)
            - name: LOOM_HEALTH_PORT
              value: {{ .Values.ports.solverHealth | quote }}
            {{- with $s.env }}
            {{- toYaml . | nindent 12 }}
            {{- end }}
          ports:
            - name: grpc
              containerPort: {{ .Values.ports.solver }}
              protocol: TCP
            {{- if $secured }}
            - name: grpc-token
              containerPort: {{ .Values.ports.token }}
              protocol: TCP
            {{- end }}
            - name: health
              containerPort: {{ .Values.ports.solverHealth }}
              protocol: TCP
          # The health port opens once the solver has reached every model, bound the project and caught up.
          startupProbe:
            grpc:
              port: {{ .Values.ports.solverHealth }}
            periodSeconds: 5
            failureThreshold: {{ max 1 (div (int $s.startupSeconds) 5) }}
          # NOT_SERVING while a model it reached does not bind (another interface): not ready, so that a
          # rollout of the models waits, but left running to say why.
          readinessProbe:
            grpc:
              port: {{ .Values.ports.solverHealth }}
            periodSeconds: 5
            failureThreshold: 2
          # Alive is answering at all: a restart would not make a model bind, so liveness asks the health
          # port's listener, not its SERVING status.
          livenessProbe:
            tcpSocket:
              port: health
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          resources:
            {{- toYaml $s.resources | nindent 12 }}
          securityContext:
            {{- toYaml .Values.securityContext | nindent 12 }}
          volumeMounts:
            - name: journal
              mountPath: /var/lib/loom
            - name: project
              mountPath: /etc/loom/project
              readOnly: true
            - name: tmp
              mountPath: /tmp
            {{- if $secured }}
            - name: tls
              mountPath: /etc/loom/tls
              readOnly: true
            - name: tokens
              mountPath: /etc/loom/tokens
              readOnly: true
            {{- end }}
      volumes:
        - name: project
          configMap:
            name: {{ $fullname }}-project
        - name: tmp
          emptyDir: {}
        {{- if $secured }}
        - name: tls
          secret:
            secretName: {{ include "loom.tlsSecret" (list . $identity) }}
            defaultMode: 0440
        - name: tokens
          secret:
            secretName: {{ $fullname }}-tokens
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
  volumeClaimTemplates:
    - metadata:
        name: journal
        labels:
          {{- include "loom.selector" (list . "solver") | nindent 10 }}
      spec:
        accessModes:
          {{- toYaml $s.persistence.accessModes | nindent 10 }}
        {{- with $s.persistence.storageClassName }}
        storageClassName: {{ . | quote }}
        {{- end }}
        resources:
          requests:
            storage: {{ $s.persistence.size }}
---
# The StatefulSet's governing Service: the solver pod's stable name.
apiVersion: v1
kind: Service
metadata:
  name: {{ $fullname }}-solver-headless
  labels:
    {{- include "loom.labels" . | nindent 4 }}
    app.kubernetes.io/component: solver
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    {{- include "loom.selector" (list . "solver") | nindent 4 }}
  ports:
    - name: grpc
      port: {{ .Values.ports.solver }}
      targetPort: grpc
      appProtocol: grpc
---
# Where the CLI and other services reach the solver (LOOM_SOLVER=HOST:PORT).
apiVersion: v1
kind: Service
metadata:
  name: {{ $fullname }}-solver
  labels:
    {{- include "loom.labels" . | nindent 4 }}
    app.kubernetes.io/component: solver
  {{- with $s.service.annotations }}
  annotations:
    {{- toYaml . | nindent 4 }}
  {{- end }}
spec:
  type: {{ $s.service.type }}
  selector:
    {{- include "loom.selector" (list . "solver") | nindent 4 }}
  ports:
    - name: grpc
      port: {{ .Values.ports.solver }}
      targetPort: grpc
      appProtocol: grpc
    {{- if $secured }}
    - name: grpc-token
      port: {{ .Values.ports.token }}
      targetPort: grpc-token
      appProtocol: grpc
    {{- end }}
