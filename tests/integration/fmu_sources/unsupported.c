/* The FMI 3.0 functions lag3.c does not support: fmpy binds every function of the standard when it
 * loads an FMU, so each must exist; none is called for this FMU (it declares no clocks, arrays,
 * FMU states, directional derivatives or scheduled execution).  Each answers fmi3Error (3); the
 * scheduled-execution instantiation answers no instance.  This file does not include the FMI headers:
 * the symbols need no prototypes, and none of these is ever called through one. */

void *fmi3InstantiateScheduledExecution() { return 0; }
int fmi3ActivateModelPartition() { return 3; }
int fmi3DeserializeFMUState() { return 3; }
int fmi3EnterConfigurationMode() { return 3; }
int fmi3EvaluateDiscreteStates() { return 3; }
int fmi3ExitConfigurationMode() { return 3; }
int fmi3FreeFMUState() { return 3; }
int fmi3GetAdjointDerivative() { return 3; }
int fmi3GetBinary() { return 3; }
int fmi3GetBoolean() { return 3; }
int fmi3GetClock() { return 3; }
int fmi3GetDirectionalDerivative() { return 3; }
int fmi3GetFMUState() { return 3; }
int fmi3GetFloat32() { return 3; }
int fmi3GetInt16() { return 3; }
int fmi3GetInt32() { return 3; }
int fmi3GetInt8() { return 3; }
int fmi3GetIntervalDecimal() { return 3; }
int fmi3GetIntervalFraction() { return 3; }
int fmi3GetNumberOfVariableDependencies() { return 3; }
int fmi3GetOutputDerivatives() { return 3; }
int fmi3GetShiftDecimal() { return 3; }
int fmi3GetShiftFraction() { return 3; }
int fmi3GetString() { return 3; }
int fmi3GetUInt16() { return 3; }
int fmi3GetUInt32() { return 3; }
int fmi3GetUInt64() { return 3; }
int fmi3GetUInt8() { return 3; }
int fmi3GetVariableDependencies() { return 3; }
int fmi3SerializeFMUState() { return 3; }
int fmi3SerializedFMUStateSize() { return 3; }
int fmi3SetBinary() { return 3; }
int fmi3SetBoolean() { return 3; }
int fmi3SetClock() { return 3; }
int fmi3SetFMUState() { return 3; }
int fmi3SetFloat32() { return 3; }
int fmi3SetInt16() { return 3; }
int fmi3SetInt32() { return 3; }
int fmi3SetInt8() { return 3; }
int fmi3SetIntervalDecimal() { return 3; }
int fmi3SetIntervalFraction() { return 3; }
int fmi3SetShiftDecimal() { return 3; }
int fmi3SetShiftFraction() { return 3; }
int fmi3SetString() { return 3; }
int fmi3SetUInt16() { return 3; }
int fmi3SetUInt32() { return 3; }
int fmi3SetUInt64() { return 3; }
int fmi3SetUInt8() { return 3; }
