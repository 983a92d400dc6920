/* Message types, error codes and body sizes of SeReS protocol v1 (protocol/SPEC.md) plus the
 * optional on-board computation messages of this firmware (firmware/README.md, "Optional messages"). */
#ifndef SERES_PROTO_H
#define SERES_PROTO_H

enum {
    T_HELLO_REQ = 0x01, T_PING = 0x02, T_MOVE = 0x03, T_READ = 0x04, T_SWEEP = 0x05,
    T_ABORT = 0x06, T_STATUS_REQ = 0x07, T_CONFIG_GET = 0x08, T_CONFIG_SET = 0x09,
    /* optional (SPEC 9) */
    T_CAPS_REQ = 0x0A,
    T_EIM = 0x10, T_BAYES_RESET = 0x11, T_BAYES_MODEL = 0x12, T_BAYES_UPDATE = 0x13,
    T_BAYES_GET = 0x14, T_MODEL_BEGIN = 0x15, T_MODEL_CHUNK = 0x16, T_MODEL_COMMIT = 0x17,
    T_MODEL_INFO_REQ = 0x18, T_LOCATE = 0x19, T_STALL = 0x1F,

    T_HELLO = 0x81, T_PONG = 0x82, T_MOVED = 0x83, T_READING_RAW = 0x84, T_READING_STATS = 0x85,
    T_SAMPLE = 0x86, T_DONE = 0x87, T_ACK = 0x88, T_STATUS = 0x89, T_CONFIG = 0x8A, T_CAPS = 0x8B,
    T_EIM_RESULT = 0x90, T_BAYES_RESULT = 0x93, T_BAYES_ROW = 0x94, T_MODEL_INFO = 0x98,
    T_LOCATE_STEP = 0x99, T_LOCATE_RESULT = 0x9A,
    T_ERROR = 0xFF,
};

enum {
    E_BAD_VERSION = 1, E_UNKNOWN_TYPE = 2, E_BAD_LENGTH = 3, E_OUT_OF_RANGE = 4, E_BUSY = 5,
    E_BAD_ARGUMENT = 6, E_NOT_SUPPORTED = 7, E_INTERNAL = 8,
};

enum { K_SERVO_SPEED = 1, K_SETTLE_MS = 2, K_ADC_AVERAGING = 3 };
enum { SWEEP_COMPLETE = 0, SWEEP_ABORTED = 1, SWEEP_ERROR = 2 };

/* CAPABILITIES (SPEC 9): bit t set = request type t (0x00..0x1F) implemented. v1 core 0x01..0x09,
 * CAPABILITIES_REQ 0x0A, EIM and Bayes 0x10..0x14, the model store and LOCATE 0x15..0x19, and in the test image the 0x1F STALL hook. */
#define CAPS_CORE 0x000007FEUL
#define CAPS_COMPUTE 0x03FF0000UL /* EIM, Bayes 0x10..0x14; model store 0x15..0x18; LOCATE 0x19 */
#ifdef SERES_TEST_HOOKS
#define CAPS_TYPES_LO (CAPS_CORE | CAPS_COMPUTE | (1UL << 0x1F))
#else
#define CAPS_TYPES_LO (CAPS_CORE | CAPS_COMPUTE)
#endif

#define MAX_RAW_READ 28
#define MAX_SWEEP_SAMPLES 24
#define MAX_READ_N 4096

#endif
