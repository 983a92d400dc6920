/*
 * seres-sim: the SeReS reference firmware on a simulated ATmega128 (simavr), processor in the loop.
 *
 *   seres-sim [--elf build/seres.elf] [--speed 1.0] [--physics] [--adc-counts N] [--no-hold]
 *             [--eeprom FILE] [--ee-write-ms 8.5] [--verbose]
 *
 * - ATmega128 at 4 MHz, VCC = AVCC = AREF = 5 V.
 * - UART0 is bridged to a fresh pty; its slave path is the FIRST line on stdout (just the path).
 *   Received bytes are fed into the UART as fast as its receive FIFO takes them, and simavr delivers
 *   them to the firmware at the configured baud rate (38400 with U2X: ~286 us per byte).
 * - Servo pose: the harness measures the pulse widths on OC1A (PB5, yaw) and OC1B (PB6, pitch) and maps
 *   1..2 ms to -50..+50 degrees. simavr 1.6 maps Timer1/3 WGM mode 14 to phase-correct PWM; the harness
 *   patches wgm_op[14] to fast PWM with TOP = ICR, as on the real chip.
 * - ADC: on every conversion start the harness injects the channel's voltage. With --physics it asks the
 *   controlling process over stdin/stdout (line protocol below); otherwise every channel reads
 *   --adc-counts (default 0).
 * - Time: the simulation is paced so that simulated time runs at --speed times wall-clock time
 *   (0 = as fast as the host allows). Host timeouts therefore stay meaningful in simulated time.
 * - EEPROM: simavr stores a byte at once; the harness holds EECR.EEWE (busy) for --ee-write-ms after each
 *   write (8.5 ms, the ATmega128's typical write time; 0 = simavr's instant writes), so firmware that
 *   polls EEWE waits as long as on the chip. With --eeprom FILE the EEPROM is loaded from FILE at start and
 *   saved to it after every completed write (atomically, via FILE.tmp) and at exit.
 * - --hold (default): the CPU is held in reset until a client opens the pty (then 50 ms more), so the boot
 *   HELLO (seq 0) is not lost to pyserial's input flush.
 *
 * Control protocol (--physics), one line each, after the pty path line:
 *   harness -> host   "A <channel> <yaw_deg> <pitch_deg> <cycle>"   the host answers one line "<millivolts>"
 *   harness -> host   "M <pin> <level> <cycle>"   PORTC marker pin change (firmware compute markers)
 *   harness -> host   "R <cycle>"                  the MCU was reset (watchdog) and the firmware restarts
 *   harness -> host   "S <min_sp> <bytes>"         at exit: the stack's low-water mark and peak depth
 * stdout is reserved for this protocol; simavr's own chatter goes to stderr. EOF on stdin ends the run.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_eeprom.h"
#include "avr_ioport.h"
#include "avr_timer.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_irq.h"

DEFINE_FIFO(uint16_t, uart_fifo); /* accessors for the UART receive FIFO (header declares it) */

#define FREQ 4000000UL
#define SERVICE_CYCLES 1000 /* poll the pty every 250 us of simulated time */

static volatile sig_atomic_t g_stop;
static avr_t *avr;
static FILE *ctl_out;
static int ctl_in = -1;
static int pty_fd = -1;
static int opt_physics, opt_verbose, opt_hold = 1;
static double opt_speed = 1.0;
static int opt_adc_counts;
static const char *opt_eeprom;
static double opt_ee_write_ms = 8.5;
static volatile int ee_dirty; /* a write completed since the last save */
static avr_uart_t *uart0;
static avr_irq_t *adc_irq;

/* host -> AVR bytes not yet taken by the UART */
static uint8_t rxq[4096];
static size_t rxq_head, rxq_len;

/* measured servo pulses */
static uint64_t rise_cycle[2];
static double pulse_us[2] = { 1500.0, 1500.0 };

static void on_signal(int sig) { (void)sig; g_stop = 1; }

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static double pose_deg(int axis) { return (pulse_us[axis] - 1500.0) / 10.0; }

/* ---------------------------------------------------------------------------------------------- */
static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    uint8_t b = (uint8_t)value;
    if (pty_fd >= 0) {
        ssize_t n = write(pty_fd, &b, 1);
        (void)n; /* EAGAIN (nobody reading, buffer full) drops the byte, like an unconnected wire */
    }
}

static void feed_uart(void)
{
    while (rxq_len && !uart_fifo_isfull(&uart0->input)) {
        uint8_t b = rxq[rxq_head];
        rxq_head = (rxq_head + 1) % sizeof rxq;
        rxq_len--;
        avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), b);
    }
}

static int read_line(int fd, char *buf, size_t n)
{
    size_t i = 0;
    while (i + 1 < n) {
        char c;
        ssize_t r = read(fd, &c, 1);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return -1;
        if (c == '\n') break;
        buf[i++] = c;
    }
    buf[i] = 0;
    return (int)i;
}

static void adc_trigger_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    union {
        avr_adc_mux_t mux;
        uint32_t v;
    } e = { .v = value };
    if (e.mux.kind != ADC_MUX_SINGLE || e.mux.src > 7) return;
    int ch = e.mux.src;
    long mv;
    if (opt_physics) {
        char line[64];
        fprintf(ctl_out, "A %d %.4f %.4f %llu\n", ch, pose_deg(0), pose_deg(1), (unsigned long long)avr->cycle);
        fflush(ctl_out);
        if (read_line(ctl_in, line, sizeof line) < 0) {
            g_stop = 1;
            mv = 0;
        } else {
            mv = strtol(line, NULL, 10);
        }
    } else {
        mv = (opt_adc_counts * 5000L + 1022) / 1023; /* ceil: reads back as exactly opt_adc_counts */
    }
    if (mv < 0) mv = 0;
    if (mv > 5000) mv = 5000;
    avr_raise_irq(adc_irq + ch, (uint32_t)mv);
}

static void servo_pin_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    int axis = (int)(intptr_t)param;
    if (value) {
        rise_cycle[axis] = avr->cycle;
    } else if (rise_cycle[axis]) {
        double us = (double)(avr->cycle - rise_cycle[axis]) * 1e6 / FREQ;
        if (us >= 500.0 && us <= 2500.0) pulse_us[axis] = us;
        if (opt_verbose > 1) fprintf(stderr, "pulse %d %.2f us\n", axis, us);
    }
}

static void marker_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    int pin = (int)(intptr_t)param;
    if (opt_physics) {
        fprintf(ctl_out, "M %d %u %llu\n", pin, value ? 1 : 0, (unsigned long long)avr->cycle);
        fflush(ctl_out);
    }
}

/* restarts (watchdog): simavr's avr_reset() calls the core's reset hook */
static void (*core_reset)(struct avr_t *);
static volatile int g_reset_seen;
static void reset_hook(struct avr_t *a)
{
    g_reset_seen = 1;
    if (core_reset) core_reset(a);
}

/* pacing is done by the main loop; simavr's own sleep callback would usleep() as well */
static void no_sleep(avr_t *a, avr_cycle_count_t how_long) { (void)a; (void)how_long; }

static avr_timer_t *find_timer(char name)
{
    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (!strcmp(io->kind, "timer") && ((avr_timer_t *)io)->name == name) return (avr_timer_t *)io;
    return NULL;
}

static avr_uart_t *find_uart(char name)
{
    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (!strcmp(io->kind, "uart") && ((avr_uart_t *)io)->name == name) return (avr_uart_t *)io;
    return NULL;
}

static int open_pty(char *path, size_t n)
{
    int fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (fd < 0 || grantpt(fd) < 0 || unlockpt(fd) < 0) return -1;
    if (ptsname_r(fd, path, n) != 0) return -1;
    int s = open(path, O_RDWR | O_NOCTTY);
    if (s >= 0) { /* raw slave side, so the client sees bytes as sent */
        struct termios t;
        if (tcgetattr(s, &t) == 0) {
            cfmakeraw(&t);
            tcsetattr(s, TCSANOW, &t);
        }
        close(s);
    }
    fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
    return fd;
}

static int ctl_eof(void)
{
    if (!opt_physics) return 0;
    struct pollfd p = { .fd = ctl_in, .events = POLLIN };
    if (poll(&p, 1, 0) > 0) {
        char c;
        if (read(ctl_in, &c, 1) <= 0) return 1;
    }
    return 0;
}

/* Wait (real time) until a client opens the pty slave: the master reports POLLHUP until then. */
static int wait_for_client(void)
{
    while (!g_stop) {
        struct pollfd p = { .fd = pty_fd, .events = POLLIN };
        int r = poll(&p, 1, 20);
        if (r > 0 && !(p.revents & POLLHUP)) return 0;
        if (r == 0) return 0; /* no hang-up reported: a client has the slave open */
        if (ctl_eof()) return -1;
        usleep(20000);
    }
    return -1;
}

static void service(double t0)
{
    /* host -> AVR */
    if (rxq_len < sizeof rxq) {
        uint8_t buf[256];
        size_t room = sizeof rxq - rxq_len;
        ssize_t n = read(pty_fd, buf, room < sizeof buf ? room : sizeof buf);
        for (ssize_t i = 0; i < n; i++) rxq[(rxq_head + rxq_len++) % sizeof rxq] = buf[i];
    }
    feed_uart();
    if (ctl_eof()) g_stop = 1;
    /* pacing: never let simulated time run ahead of speed x wall time */
    if (opt_speed > 0) {
        double sim_s = (double)avr->cycle / FREQ;
        double ahead = sim_s / opt_speed - (now_s() - t0);
        if (ahead > 0.002) {
            /* sleep until then, or until the host sends something; a pty without a client reports
             * POLLHUP at once, so then just sleep */
            struct pollfd p[2] = { { .fd = pty_fd, .events = POLLIN }, { .fd = ctl_in, .events = POLLIN } };
            int r = poll(p, opt_physics ? 2 : 1, (int)(ahead * 1000));
            if (r > 0 && (p[0].revents & POLLHUP)) usleep((useconds_t)(ahead * 1e6));
        }
    }
}

static void eeprom_io(int save)
{
    if (!opt_eeprom) return;
    static uint8_t ee[4096];
    avr_eeprom_desc_t d = { .ee = ee, .offset = 0, .size = sizeof ee };
    if (save) {
        /* simavr's EEPROM ioctl returns -1 even when it has copied the data: do not trust the result */
        avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &d);
        char tmp[4096];
        snprintf(tmp, sizeof tmp, "%s.tmp", opt_eeprom);
        FILE *f = fopen(tmp, "wb");
        if (!f || fwrite(d.ee, 1, d.size, f) != d.size || fclose(f) != 0 || rename(tmp, opt_eeprom) != 0)
            fprintf(stderr, "seres-sim: %s: cannot save the EEPROM: %s\n", opt_eeprom, strerror(errno));
    } else {
        FILE *f = fopen(opt_eeprom, "rb");
        if (!f) return;
        size_t n = fread(ee, 1, sizeof ee, f);
        fclose(f);
        d.size = (uint32_t)n;
        if (n) avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d);
    }
}

/* EEPROM write time: ATmega128 EECR (I/O 0x1C, data 0x3C), EEMWE bit 2, EEWE bit 1. simavr's handler stores
 * the byte at once; this wrapper then holds EEWE set for --ee-write-ms, as the chip does. */
#define EECR_DATA 0x3C
#define EEWE_BIT 1
#define EEMWE_BIT 2
static avr_io_write_t ee_orig_write;
static void *ee_orig_param;

static avr_cycle_count_t ee_write_done(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)when;
    (void)param;
    a->data[EECR_DATA] &= (uint8_t)~(1u << EEWE_BIT);
    ee_dirty = 1;
    return 0;
}

static void ee_write_hook(avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    (void)param;
    int start = (a->data[EECR_DATA] & (1u << EEMWE_BIT)) && (v & (1u << EEWE_BIT));
    ee_orig_write(a, addr, v, ee_orig_param);
    if (!start) return;
    if (opt_ee_write_ms > 0) {
        a->data[EECR_DATA] |= (uint8_t)(1u << EEWE_BIT);
        avr_cycle_timer_register_usec(a, (uint32_t)(opt_ee_write_ms * 1000.0), ee_write_done, NULL);
    } else {
        ee_dirty = 1;
    }
}

static void usage(void)
{
    fprintf(stderr, "usage: seres-sim [--elf FILE] [--speed X] [--physics] [--adc-counts N] [--no-hold]\n"
                    "                 [--eeprom FILE] [--ee-write-ms MS] [--verbose]\n");
}

int main(int argc, char **argv)
{
    const char *elf = "build/seres.elf";
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--elf") && i + 1 < argc) elf = argv[++i];
        else if (!strcmp(a, "--speed") && i + 1 < argc) opt_speed = atof(argv[++i]);
        else if (!strcmp(a, "--physics")) opt_physics = 1;
        else if (!strcmp(a, "--adc-counts") && i + 1 < argc) opt_adc_counts = atoi(argv[++i]);
        else if (!strcmp(a, "--no-hold")) opt_hold = 0;
        else if (!strcmp(a, "--eeprom") && i + 1 < argc) opt_eeprom = argv[++i];
        else if (!strcmp(a, "--ee-write-ms") && i + 1 < argc) opt_ee_write_ms = atof(argv[++i]);
        else if (!strcmp(a, "--verbose")) opt_verbose++;
        else if (!strcmp(a, "-h") || !strcmp(a, "--help")) { usage(); return 0; }
        else { usage(); return 2; }
    }

    /* stdout carries the pty path and the control protocol only; simavr prints to stdout: move it */
    int ctl_fd = dup(STDOUT_FILENO);
    dup2(STDERR_FILENO, STDOUT_FILENO);
    ctl_out = fdopen(ctl_fd, "w");
    ctl_in = STDIN_FILENO;

    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGPIPE, SIG_IGN);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "seres-sim: cannot read firmware %s\n", elf);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega128");
    if (!avr) {
        fprintf(stderr, "seres-sim: simavr has no atmega128 core\n");
        return 1;
    }
    avr_init(avr);
    fw.frequency = FREQ;
    fw.vcc = fw.avcc = fw.aref = 5000;
    avr_load_firmware(avr, &fw);
    avr->frequency = FREQ;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->log = opt_verbose ? LOG_WARNING : LOG_ERROR;
    avr->sleep = no_sleep;
    core_reset = avr->reset;
    avr->reset = reset_hook;

    /* simavr 1.6: WGM 14 on the 16-bit timers is fast PWM with TOP = ICRn, not phase correct */
    const avr_timer_wgm_t fast_icr = { .kind = avr_timer_wgm_fast_pwm, .top = avr_timer_wgm_reg_icr, .size = 16 };
    avr_timer_t *t1 = find_timer('1'), *t3 = find_timer('3');
    if (t1) t1->wgm_op[14] = fast_icr;
    if (t3) t3->wgm_op[14] = fast_icr;

    uart0 = find_uart('0');
    if (!uart0) {
        fprintf(stderr, "seres-sim: no UART0\n");
        return 1;
    }
    uint32_t flags = 0; /* no stdio echo of the firmware's bytes, no usleep() on UCSRA polling */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out_hook, NULL);

    adc_irq = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, 0);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), adc_trigger_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 5), servo_pin_hook, (void *)0);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 6), servo_pin_hook, (void *)1);
    for (int pin = 0; pin < 8; pin++)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('C'), pin), marker_hook, (void *)(intptr_t)pin);
    eeprom_io(0);
    ee_orig_write = avr->io[AVR_DATA_TO_IO(EECR_DATA)].w.c;
    ee_orig_param = avr->io[AVR_DATA_TO_IO(EECR_DATA)].w.param;
    if (ee_orig_write) {
        avr->io[AVR_DATA_TO_IO(EECR_DATA)].w.c = ee_write_hook;
    } else {
        fprintf(stderr, "seres-sim: no EEPROM write handler at EECR: EEPROM write time not modelled\n");
    }

    char path[128];
    pty_fd = open_pty(path, sizeof path);
    if (pty_fd < 0) {
        fprintf(stderr, "seres-sim: cannot create a pty: %s\n", strerror(errno));
        return 1;
    }
    fprintf(ctl_out, "%s\n", path);
    fflush(ctl_out);

    if (opt_hold) {
        if (wait_for_client() < 0) g_stop = 1;
        else usleep(50000);
    }

    double t0 = now_s();
    uint64_t next_service = 0;
    uint16_t min_sp = 0xFFFF; /* stack low-water mark */
    int rc = 0;
    while (!g_stop) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "seres-sim: firmware %s at cycle %llu (pc 0x%05x)\n",
                    state == cpu_Done ? "stopped" : "crashed", (unsigned long long)avr->cycle, avr->pc);
            rc = state == cpu_Crashed ? 3 : 0;
            break;
        }
        if (g_reset_seen) {
            g_reset_seen = 0;
            if (opt_physics) {
                fprintf(ctl_out, "R %llu\n", (unsigned long long)avr->cycle);
                fflush(ctl_out);
            }
            if (opt_verbose) fprintf(stderr, "seres-sim: reset at cycle %llu\n", (unsigned long long)avr->cycle);
        }
        uint16_t sp = (uint16_t)(avr->data[0x5D] | (avr->data[0x5E] << 8)); /* SPL, SPH */
        if (sp >= 0x100 && sp < min_sp) min_sp = sp;
        if (avr->cycle >= next_service) {
            next_service = avr->cycle + SERVICE_CYCLES;
            service(t0);
            if (ee_dirty) {
                ee_dirty = 0;
                eeprom_io(1); /* the file follows every completed write: a killed simulator loses none */
            }
        }
    }
    eeprom_io(1);
    if (pty_fd >= 0) close(pty_fd);
    if (min_sp != 0xFFFF) {
        unsigned used = (unsigned)(avr->ramend - min_sp);
        if (opt_physics) {
            fprintf(ctl_out, "S %u %u\n", (unsigned)min_sp, used);
            fflush(ctl_out);
        }
        if (opt_verbose) fprintf(stderr, "seres-sim: stack peak %u bytes (SP low-water 0x%04x)\n", used, min_sp);
    }
    if (opt_verbose) fprintf(stderr, "seres-sim: exit after %llu cycles\n", (unsigned long long)avr->cycle);
    return rc;
}
