# A model with an array and a blob output: exported journals compare both.
name: shapes
models:
  profile: {run: "shapemodels:Profile"}
