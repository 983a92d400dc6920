/* The profiler's runner (firmware/prof/profile.py): run an AVR image on simavr's ATmega128 at 4 MHz until it
 * sleeps with interrupts off, with an EEPROM image loaded. Every change of PORTA prints "A <value> <cycle>";
 * at the end, "END <state> <cycle>" and one "D addr:len <bytes>" line per SRAM range asked for (hex).
 *   run IMAGE.elf EEPROM.bin [addr:len ...]   (usage errors exit 2) */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "sim_avr.h"
#include "sim_elf.h"
#include "avr_ioport.h"
#include "avr_eeprom.h"
static avr_t *avr;
static void hook(struct avr_irq_t *irq, uint32_t v, void *p) { printf("A %u %llu\n", v & 0xff, (unsigned long long)avr->cycle); }
int main(int argc, char **argv)
{
    elf_firmware_t fw = {0};
    if (argc < 3) {
        fprintf(stderr, "usage: run IMAGE.elf EEPROM.bin [addr:len ...]\n");
        return 2;
    }
    if (elf_read_firmware(argv[1], &fw)) {
        fprintf(stderr, "run: cannot read %s\n", argv[1]);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega128");
    avr_init(avr);
    fw.frequency = 4000000;
    avr_load_firmware(avr, &fw);
    avr->frequency = 4000000;
    avr->log = LOG_ERROR;
    static uint8_t ee[4096];
    FILE *f = fopen(argv[2], "rb");
    if (!f) {
        fprintf(stderr, "run: cannot open %s\n", argv[2]);
        return 2;
    }
    size_t n = fread(ee, 1, sizeof ee, f);
    fclose(f);
    avr_eeprom_desc_t d = { .ee = ee, .offset = 0, .size = n };
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('A'), IOPORT_IRQ_PIN_ALL), hook, NULL);
    int st = cpu_Running;
    while (st != cpu_Done && st != cpu_Crashed && avr->cycle < 4000000ULL * 600) st = avr_run(avr);
    printf("END %d %llu\n", st, (unsigned long long)avr->cycle);
    for (int i = 3; i < argc; i++) {
        unsigned a, l;
        sscanf(argv[i], "%x:%x", &a, &l);
        printf("D %s", argv[i]);
        for (unsigned k = 0; k < l; k++) printf(" %02x", avr->data[a + k]);
        printf("\n");
    }
    return 0;
}
