/* The FMI 2.0 functions lag2.c does not support (co-simulation, FMU states, directional derivatives, Boolean
 * and String variables): fmpy binds every function of the standard when it loads an FMU, so each must exist;
 * none is called for this FMU.  Each answers fmi2Error (3).  No FMI header here: the symbols need no
 * prototypes, and none of these is ever called through one. */

int fmi2CancelStep() { return 3; }
int fmi2DeSerializeFMUstate() { return 3; }
int fmi2DoStep() { return 3; }
int fmi2FreeFMUstate() { return 3; }
int fmi2GetBoolean() { return 3; }
int fmi2GetBooleanStatus() { return 3; }
int fmi2GetDirectionalDerivative() { return 3; }
int fmi2GetFMUstate() { return 3; }
int fmi2GetIntegerStatus() { return 3; }
int fmi2GetRealOutputDerivatives() { return 3; }
int fmi2GetRealStatus() { return 3; }
int fmi2GetStatus() { return 3; }
int fmi2GetString() { return 3; }
int fmi2GetStringStatus() { return 3; }
int fmi2SerializeFMUstate() { return 3; }
int fmi2SerializedFMUstateSize() { return 3; }
int fmi2SetBoolean() { return 3; }
int fmi2SetFMUstate() { return 3; }
int fmi2SetRealInputDerivatives() { return 3; }
int fmi2SetString() { return 3; }
