# Outcome of a simulation-control request, shaped like simulation_interfaces/msg/Result.

uint8 RESULT_OK = 1
uint8 RESULT_NOT_FOUND = 2
uint8 RESULT_INCORRECT_STATE = 3
uint8 RESULT_OPERATION_FAILED = 4

# One of the RESULT_* constants.
uint8 result

# Human-readable reason when result is not RESULT_OK.
string error_message
