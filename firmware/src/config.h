/* SeReS reference firmware: build-time configuration and pin map (ATmega128L at 4 MHz). */
#ifndef SERES_CONFIG_H
#define SERES_CONFIG_H

#include <stdint.h>

#ifndef F_CPU
#error "F_CPU must be defined (the Makefile passes -DF_CPU=4000000UL)"
#endif

#define FW_MAJOR 0
#define FW_MINOR 1
#define FW_PATCH 0

#define PROTOCOL_VERSION 1
#define DEFAULT_MODULE_ID 0x0042
#define ADC_BITS 10
#define DOCK_FACES 4

/* Servo limits reported in HELLO, centidegrees. */
#define POSE_MIN_CDEG (-5000)
#define POSE_MAX_CDEG 5000

/* CONFIG defaults (live in RAM, lost on reset) and ranges (SPEC 4.3). */
#define DEFAULT_SERVO_SPEED 20000 /* cdeg/s, as the mock */
#define DEFAULT_SETTLE_MS 30
#define DEFAULT_ADC_AVERAGING 1
#define SERVO_SPEED_MIN 100
#define SERVO_SPEED_MAX 60000
#define SETTLE_MS_MAX 5000
#define ADC_AVERAGING_MAX 64

/* UART0: 38400 baud with U2X: UBRR = F_CPU / (8 * baud) - 1 = 12 (0.2 % error at 4 MHz). */
#define UART_BAUD 38400UL
#define UART_UBRR ((F_CPU / (8UL * UART_BAUD)) - 1UL)

/* Pins.
 *   PB5 / OC1A  yaw servo pulse      PB6 / OC1B  pitch servo pulse
 *   PF0..PF3    ADC0..3, dock faces 0..3 (detector outputs)
 *   PC7         "compute" marker: high while EIM / Bayes run (the simulator measures it)
 */
#define MARK_DDR DDRC
#define MARK_PORT PORTC
#define MARK_BIT 7

#endif
