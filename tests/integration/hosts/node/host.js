// A Loom model host in Node.js, written against the contract alone (proto/loom/v1).
//
//   node host.js [--mode MODE] [--port-file FILE] [--port 0]
//
// It serves loom.v1.ModelService for one model, "Sum": a row of n pieces of
// length a, whose total length is a * n and whose span is [0, a * n]. Beside it,
// the standard health service (grpc.health.v1.Health/Check) answers SERVING.
// It binds 127.0.0.1 (any free port unless --port), then writes the port to
// --port-file (to a temporary file renamed into place, so a reader never sees
// half of it).
//
// --mode chooses a way of breaking the contract in EvaluateModel, for the tests
// of the solver's checks. Every mode answers correctly while the input a is at
// its default (360 mm), so the project's initial solve succeeds; once a is set
// to anything else, the reply is:
//   ok             correct
//   omit           without total
//   text           total as a text Value
//   nan            total a real NaN
//   out_of_bounds  total twice its declared maximum
//   unknown        with an extra output, bogus, that the interface does not declare
//   wrong_shape    span with 3 elements where the interface declares shape [2]
"use strict";

const fs = require("fs");
const path = require("path");
const { parseArgs } = require("util");
const grpc = require("@grpc/grpc-js");
const protoLoader = require("@grpc/proto-loader");

const ROOT = path.resolve(__dirname, "..", "..", "..", "..");
const MODES = ["ok", "omit", "text", "nan", "out_of_bounds", "unknown", "wrong_shape"];
const LOAD_OPTIONS = { keepCase: true, longs: Number, enums: String, defaults: false, oneofs: true };

const A_DEFAULT = 360; // mm
const N_DEFAULT = 2;
const TOTAL_MAXIMUM = 1e6; // mm

const INTERFACE = {
  name: "Sum",
  version: "1.0.0-node",
  description: "A row of n pieces of length a: its total length a * n and its span [0, a * n].",
  parameters: [
    { name: "a", type: "VALUE_TYPE_REAL", unit: "mm", minimum: 0, causality: "CAUSALITY_INPUT",
      default: { real: A_DEFAULT }, description: "Length of one piece." },
    { name: "n", type: "VALUE_TYPE_INTEGER", minimum: 1, causality: "CAUSALITY_INPUT",
      default: { integer: N_DEFAULT }, description: "Number of pieces." },
    { name: "total", type: "VALUE_TYPE_REAL", unit: "mm", minimum: 0, maximum: TOTAL_MAXIMUM,
      causality: "CAUSALITY_OUTPUT", description: "Length of the row, a * n." },
    { name: "span", type: "VALUE_TYPE_ARRAY", unit: "mm", shape: [2], causality: "CAUSALITY_OUTPUT",
      description: "Where the row starts and ends: [0, a * n]." },
  ],
  dependencies: [
    { output: "total", inputs: ["a", "n"] },
    { output: "span", inputs: ["a", "n"] },
  ],
};

// The inputs as numbers, defaults for the missing ones; a list of problems if any is bad.
function readInputs(inputs) {
  const expected = { a: "real", n: "integer" };
  const values = { a: A_DEFAULT, n: N_DEFAULT };
  const problems = [];
  for (const [name, value] of Object.entries(inputs)) {
    if (!(name in expected)) problems.push(`${name}: no such input`);
    else if (value.kind !== expected[name]) problems.push(`${name}: expected ${expected[name]}, got ${value.kind}`);
    else values[name] = value[value.kind];
  }
  return { values, problems };
}

function evaluate(mode, { a, n }) {
  const total = a * n;
  const outputs = {
    total: { real: total },
    span: { array: { shape: [2], data: [0, total] } },
  };
  if (a === A_DEFAULT) return outputs; // the initial solve: always correct
  switch (mode) {
    case "omit": delete outputs.total; break;
    case "text": outputs.total = { text: String(total) }; break;
    case "nan": outputs.total = { real: NaN }; break;
    case "out_of_bounds": outputs.total = { real: 2 * TOTAL_MAXIMUM }; break;
    case "unknown": outputs.bogus = { real: total }; break;
    case "wrong_shape": outputs.span = { array: { shape: [3], data: [0, total / 2, total] } }; break;
  }
  return outputs;
}

function main() {
  const { values: args } = parseArgs({
    options: { mode: { type: "string", default: "ok" }, "port-file": { type: "string" },
               port: { type: "string", default: "0" } },
  });
  if (!MODES.includes(args.mode)) {
    console.error(`host.js: --mode must be one of ${MODES.join(", ")}`);
    process.exit(2);
  }
  const loom = grpc.loadPackageDefinition(protoLoader.loadSync(
    "loom/v1/model.proto", { ...LOAD_OPTIONS, includeDirs: [path.join(ROOT, "proto")] })).loom.v1;
  const health = grpc.loadPackageDefinition(protoLoader.loadSync(
    path.join(__dirname, "health.proto"), LOAD_OPTIONS)).grpc.health.v1;

  const server = new grpc.Server();
  server.addService(loom.ModelService.service, {
    DescribeModel(call, callback) {
      callback(null, { interface: INTERFACE });
    },
    EvaluateModel(call, callback) {
      const started = process.hrtime.bigint();
      const { values, problems } = readInputs(call.request.inputs || {});
      if (problems.length) {
        callback({ code: grpc.status.INVALID_ARGUMENT, details: problems.join("; ") });
        return;
      }
      const outputs = evaluate(args.mode, values);
      const nanos = process.hrtime.bigint() - started;
      callback(null, { outputs, compute_duration: { seconds: Number(nanos / 1000000000n), nanos: Number(nanos % 1000000000n) } });
    },
  });
  server.addService(health.Health.service, {
    Check(call, callback) {
      const service = call.request.service || ""; // an empty string is left out of the decoded message
      if (["", "loom.v1.ModelService"].includes(service)) callback(null, { status: "SERVING" });
      else callback({ code: grpc.status.NOT_FOUND, details: `unknown service ${service}` });
    },
  });

  server.bindAsync(`127.0.0.1:${args.port}`, grpc.ServerCredentials.createInsecure(), (err, port) => {
    if (err) {
      console.error(`host.js: cannot bind: ${err.message}`);
      process.exit(1);
    }
    if (args["port-file"]) {
      fs.writeFileSync(`${args["port-file"]}.tmp`, `${port}\n`);
      fs.renameSync(`${args["port-file"]}.tmp`, args["port-file"]);
    }
    console.log(`Sum (mode ${args.mode}) serving on 127.0.0.1:${port}`);
  });
  for (const signal of ["SIGTERM", "SIGINT"]) {
    process.on(signal, () => server.tryShutdown(() => process.exit(0)));
  }
}

main();
