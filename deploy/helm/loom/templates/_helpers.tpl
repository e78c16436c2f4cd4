{{/*
The release's name prefix: the release name when it has "loom" in it, else RELEASE-loom.
*/}}
{{- define "loom.fullname" -}}
{{- if .Values.fullnameOverride -}}
{{- .Values.fullnameOverride | trunc 40 | trimSuffix "-" -}}
{{- else if contains .Chart.Name .Release.Name -}}
{{- .Release.Name | trunc 40 | trimSuffix "-" -}}
{{- else -}}
{{- printf "%s-%s" .Release.Name .Chart.Name | trunc 40 | trimSuffix "-" -}}
{{- end -}}
{{- end -}}

{{- define "loom.labels" -}}
app.kubernetes.io/name: {{ .Chart.Name }}
app.kubernetes.io/instance: {{ .Release.Name }}
app.kubernetes.io/version: {{ .Chart.AppVersion | quote }}
app.kubernetes.io/managed-by: {{ .Release.Service }}
helm.sh/chart: {{ printf "%s-%s" .Chart.Name .Chart.Version }}
{{- with .Values.commonLabels }}
{{ toYaml . }}
{{- end }}
{{- end -}}

{{/* The labels that select the pods of one component: (list $ "solver") or (list $ "model" NAME). */}}
{{- define "loom.selector" -}}
{{- $root := index . 0 -}}
app.kubernetes.io/name: {{ $root.Chart.Name }}
app.kubernetes.io/instance: {{ $root.Release.Name }}
app.kubernetes.io/component: {{ index . 1 }}
{{- if gt (len .) 2 }}
loom.dev/model: {{ index . 2 }}
{{- end }}
{{- end -}}

{{- define "loom.image" -}}
{{- printf "%s:%s" .Values.image.repository (.Values.image.tag | default .Chart.AppVersion) -}}
{{- end -}}

{{/*
The project file, parsed and checked: the YAML of its mapping. Fails with a message saying what to do.
*/}}
{{- define "loom.project" -}}
{{- if not .Values.project -}}
{{- fail "no project file: pass one with --set-file project=PATH (e.g. --set-file project=examples/door/project.yaml)" -}}
{{- end -}}
{{- $p := .Values.project -}}
{{- if kindIs "string" $p -}}
{{- $p = fromYaml $p -}}
{{- if hasKey $p "Error" -}}
{{- fail (printf "the project file is not YAML: %s" $p.Error) -}}
{{- end -}}
{{- end -}}
{{- if not (kindIs "map" $p) -}}
{{- fail "the project file is not a mapping (name:, models:, ...)" -}}
{{- end -}}
{{- if not (kindIs "map" $p.models) -}}
{{- fail "the project file has no models: mapping" -}}
{{- end -}}
{{- if and (hasKey $p "security") .Values.insecure -}}
{{- fail (printf "project %v has a security: section, so it runs with mutual TLS: unset insecure" $p.name) -}}
{{- end -}}
{{- if and (not (hasKey $p "security")) (not .Values.insecure) -}}
{{- fail (printf "project %v has no security: section, so its services would serve plaintext to the whole cluster: add a security: section (docs/security.md) or pass --set insecure=true (the NetworkPolicy is then the only fence)" $p.name) -}}
{{- end -}}
{{- toYaml $p -}}
{{- end -}}

{{/*
The hosted models (entries with run:), by project name: {key: Kubernetes name part, run, options, replicas,
settings: .Values.model merged with .Values.modelOverrides.NAME}. Models with address: are not here.
*/}}
{{- define "loom.models" -}}
{{- $p := include "loom.project" . | fromYaml -}}
{{- $fullname := include "loom.fullname" . -}}
{{- $out := dict -}}
{{- $seen := dict -}}
{{- range $name, $m := $p.models -}}
{{- if and (kindIs "map" $m) (hasKey $m "run") -}}
{{- $key := $name | lower | replace "_" "-" | trimAll "-" -}}
{{- if not (regexMatch "^[a-z0-9]([-a-z0-9]*[a-z0-9])?$" $key) -}}
{{- fail (printf "model %s: no Kubernetes name can be made of it (%q)" $name $key) -}}
{{- end -}}
{{- if has $key (list "solver" "solver-headless" "project" "tokens") -}}
{{- fail (printf "model %s: its Kubernetes name %q is the chart's own (the solver's, the project's or the tokens'); rename the model" $name $key) -}}
{{- end -}}
{{- if hasKey $seen $key -}}
{{- fail (printf "models %s and %s both become %q in Kubernetes names; rename one" (get $seen $key) $name $key) -}}
{{- end -}}
{{- if gt (len (printf "%s-%s" $fullname $key)) 63 -}}
{{- fail (printf "model %s: %s-%s is longer than the 63 characters of a Service name; a shorter release name or fullnameOverride helps" $name $fullname $key) -}}
{{- end -}}
{{- $_ := set $seen $key $name -}}
{{- $settings := mergeOverwrite (deepCopy $.Values.model) (deepCopy (get $.Values.modelOverrides $name | default dict)) -}}
{{- $replicas := 1 -}}
{{- if hasKey $m "replicas" -}}{{- $replicas = int $m.replicas -}}{{- end -}}
{{- $_ := set $out $name (dict "key" $key "run" $m.run "options" ($m.options | default dict) "replicas" $replicas "settings" $settings) -}}
{{- end -}}
{{- end -}}
{{- range $name, $_ := $.Values.modelOverrides -}}
{{- if not (hasKey $out $name) -}}
{{- fail (printf "modelOverrides.%s: the project has no hosted model (run:) of that name" $name) -}}
{{- end -}}
{{- end -}}
{{- toYaml $out -}}
{{- end -}}

{{/* The address at which the solver reaches hosted model NAME: (list $ NAME model). */}}
{{- define "loom.address" -}}
{{- $root := index . 0 -}}
{{- $name := index . 1 -}}
{{- $m := index . 2 -}}
{{- if hasKey $root.Values.addresses $name -}}
{{- get $root.Values.addresses $name -}}
{{- else -}}
{{- $host := printf "%s-%s.%s.svc.%s" (include "loom.fullname" $root) $m.key $root.Release.Namespace $root.Values.clusterDomain -}}
{{- if gt (int $m.replicas) 1 -}}
{{- printf "dns:///%s:%v" $host $root.Values.ports.model -}}
{{- else -}}
{{- printf "%s:%v" $host $root.Values.ports.model -}}
{{- end -}}
{{- end -}}
{{- end -}}

{{/* The identity of the solver's certificate: security.solver, else "solver". */}}
{{- define "loom.solverIdentity" -}}
{{- $p := include "loom.project" . | fromYaml -}}
{{- if and (hasKey $p "security") (kindIs "map" $p.security) -}}
{{- $p.security.solver | default "solver" -}}
{{- else -}}
solver
{{- end -}}
{{- end -}}

{{/* Whether the project is secured: "true" or "". */}}
{{- define "loom.secured" -}}
{{- $p := include "loom.project" . | fromYaml -}}
{{- if hasKey $p "security" -}}true{{- end -}}
{{- end -}}

{{/* The Secret of an identity's certificate: (list $ IDENTITY). */}}
{{- define "loom.tlsSecret" -}}
{{- $root := index . 0 -}}
{{- printf "%s-tls-%s" (include "loom.fullname" $root) (index . 1 | lower | replace "_" "-" | trimAll "-") | trunc 63 | trimSuffix "-" -}}
{{- end -}}

{{/* Environment every Loom container has. */}}
{{- define "loom.env" -}}
- name: HOME
  value: /tmp
- name: PYTHONDONTWRITEBYTECODE
  value: "1"
- name: LOOM_LOG_LEVEL
  value: {{ .Values.logLevel | quote }}
{{- end -}}
