/*
 * echo_sim: a simulated Arduino Uno with three HC-SR04 sensors, on libsimavr.
 *
 * Runs the firmware ELF built for the real board (atmega328p, 16 MHz),
 * unmodified. It watches the three trigger pins (PD2, PD4, PD6); after a
 * trigger pulse of at least 10 us it raises the matching echo pin (PD3, PD5,
 * PD7) after a fixed latency and keeps it high for
 *
 *     width = 2 * distance / c,   c = 331.3 + 0.606 * T_celsius   [m/s]
 *
 * timed in CPU cycles (62.5 ns). "No echo" holds the echo pin high for
 * 38 ms, as an HC-SR04 does when nothing reflects.
 *
 * Distances come from a script: one row per measurement cycle, three columns
 * (sensors A, B, C) in metres, "-" for no echo, '#' starts a comment. The
 * k-th trigger of a sensor is answered with row k (the last row repeats, or
 * the script loops with --loop).
 *
 * The UART goes to stdout (default) or to a pseudo-terminal (--pty): the
 * harness prints "PTY <path>" on stdout, then paces the simulation to the
 * wall clock so that a reader sees a board.
 *
 * Usage: echo_sim [options] firmware.elf
 *   --script FILE        distance script (default: --distances)
 *   --distances A,B,C    constant distances in m (default 0.5,0.5,0.5)
 *   --loop               loop the script instead of repeating its last row
 *   --temp CELSIUS       air temperature (default 20)
 *   --latency-us US      trigger-to-echo latency (default 200)
 *   --lines N            stop after N lines on the UART
 *   --seconds S          stop after S simulated seconds
 *   --pty                expose the UART on a pty (implies --realtime)
 *   --realtime           pace simulated time to the wall clock
 *   --events FILE        log every echo pulse produced (sensor, row, width in cycles)
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_irq.h"

#define N_SENSORS 3
#define FREQ 16000000UL
#define NO_ECHO (-1.0)
#define NO_ECHO_WIDTH_US 38000.0
#define MIN_TRIGGER_CYCLES (10 * (FREQ / 1000000UL))

static const int TRIG_BIT[N_SENSORS] = {2, 4, 6};
static const int ECHO_BIT[N_SENSORS] = {3, 5, 7};

typedef struct {
	int index;
	avr_irq_t *echo_irq;
	avr_cycle_count_t trig_rise; /* cycle of the trigger's rising edge, 0 = none */
	int trig_high;
	int busy;                    /* an echo is scheduled or in progress */
	long n_triggers;
	avr_cycle_count_t width_cycles;
} sensor_t;

static avr_t *avr;
static sensor_t sensors[N_SENSORS];
static double (*script)[N_SENSORS];
static long script_rows;
static int script_loop;
static double sound_speed;
static double latency_us = 200.0;
static long max_lines = -1;
static double max_seconds = -1.0;
static long lines_out;
static int out_fd = STDOUT_FILENO;
static int out_fd_console = STDOUT_FILENO; /* the original stdout */
static int pty_mode;
static int realtime;
static FILE *events;
static volatile sig_atomic_t stop_requested;

static void die(const char *msg)
{
	fprintf(stderr, "echo_sim: %s\n", msg);
	exit(2);
}

static void on_signal(int sig)
{
	(void)sig;
	stop_requested = 1;
}

static void add_row(double a, double b, double c)
{
	script = realloc(script, (size_t)(script_rows + 1) * sizeof *script);
	if (!script)
		die("out of memory");
	script[script_rows][0] = a;
	script[script_rows][1] = b;
	script[script_rows][2] = c;
	script_rows++;
}

static double parse_distance(const char *tok, const char *where)
{
	if (strcmp(tok, "-") == 0 || strcmp(tok, "none") == 0)
		return NO_ECHO;
	char *end = NULL;
	double v = strtod(tok, &end);
	if (!end || *end != '\0' || !(v >= 0.0) || v > 100.0) {
		fprintf(stderr, "echo_sim: bad distance '%s' in %s\n", tok, where);
		exit(2);
	}
	return v;
}

static void load_script(const char *path)
{
	FILE *f = fopen(path, "r");
	if (!f) {
		perror(path);
		exit(2);
	}
	char line[512];
	long lineno = 0;
	while (fgets(line, sizeof line, f)) {
		lineno++;
		char *hash = strchr(line, '#');
		if (hash)
			*hash = '\0';
		char *tok[N_SENSORS + 1];
		int n = 0;
		for (char *t = strtok(line, " \t\r\n,"); t; t = strtok(NULL, " \t\r\n,")) {
			if (n <= N_SENSORS)
				tok[n] = t;
			n++;
		}
		if (n == 0)
			continue;
		if (n != N_SENSORS) {
			fprintf(stderr, "echo_sim: %s:%ld: expected 3 distances, got %d\n", path, lineno, n);
			exit(2);
		}
		char where[600];
		snprintf(where, sizeof where, "%s:%ld", path, lineno);
		add_row(parse_distance(tok[0], where), parse_distance(tok[1], where), parse_distance(tok[2], where));
	}
	fclose(f);
	if (script_rows == 0)
		die("empty script");
}

static double row_distance(sensor_t *s, long *row_out)
{
	long k = s->n_triggers;
	long row = script_loop ? k % script_rows : (k < script_rows ? k : script_rows - 1);
	*row_out = row;
	return script[row][s->index];
}

static avr_cycle_count_t echo_fall(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a;
	(void)when;
	sensor_t *s = param;
	avr_raise_irq(s->echo_irq, 0);
	s->busy = 0;
	return 0;
}

static avr_cycle_count_t echo_rise(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)when;
	sensor_t *s = param;
	avr_raise_irq(s->echo_irq, 1);
	avr_cycle_timer_register(a, s->width_cycles, echo_fall, s);
	return 0;
}

static void trigger_changed(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	sensor_t *s = param;
	if (value && !s->trig_high) {
		s->trig_high = 1;
		s->trig_rise = avr->cycle;
		return;
	}
	if (value || !s->trig_high)
		return;
	s->trig_high = 0;
	if (avr->cycle - s->trig_rise < MIN_TRIGGER_CYCLES || s->busy)
		return; /* too short a trigger, or still ranging: an HC-SR04 ignores it */
	long row = 0;
	double dist = row_distance(s, &row);
	double width_s = dist == NO_ECHO ? NO_ECHO_WIDTH_US * 1e-6 : 2.0 * dist / sound_speed;
	avr_cycle_count_t width = (avr_cycle_count_t)(width_s * (double)FREQ + 0.5);
	if (width < 1)
		width = 1;
	s->width_cycles = width;
	s->busy = 1;
	if (events) {
		fprintf(events, "%ld %c %ld %.9g %llu\n", s->n_triggers, 'A' + s->index, row, dist,
			(unsigned long long)width);
		fflush(events);
	}
	s->n_triggers++;
	avr_cycle_timer_register(avr, (avr_cycle_count_t)(latency_us * (FREQ / 1000000UL)), echo_rise, s);
}

static void write_all(const uint8_t *buf, size_t n)
{
	while (n > 0) {
		ssize_t w = write(out_fd, buf, n);
		if (w < 0) {
			if (errno == EINTR)
				continue;
			if (pty_mode && (errno == EAGAIN || errno == EIO))
				return; /* nobody listening: a UART's bytes are lost, the board runs on */
			stop_requested = 1;
			return;
		}
		buf += w;
		n -= (size_t)w;
	}
}

static void uart_byte(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	uint8_t c = (uint8_t)value;
	write_all(&c, 1);
	if (c == '\n') {
		lines_out++;
		if (max_lines >= 0 && lines_out >= max_lines)
			stop_requested = 1;
	}
}

static void open_pty(void)
{
	int master = posix_openpt(O_RDWR | O_NOCTTY);
	if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0)
		die("cannot create a pty");
	const char *name = ptsname(master);
	if (!name)
		die("ptsname failed");
	/* keep the slave open in raw mode, so nothing is translated before a reader configures it */
	int slave = open(name, O_RDWR | O_NOCTTY);
	if (slave < 0)
		die("cannot open the pty slave");
	struct termios tio;
	if (tcgetattr(slave, &tio) == 0) {
		cfmakeraw(&tio);
		cfsetispeed(&tio, B115200);
		cfsetospeed(&tio, B115200);
		tcsetattr(slave, TCSANOW, &tio);
	}
	int flags = fcntl(master, F_GETFL);
	fcntl(master, F_SETFL, flags | O_NONBLOCK);
	out_fd = master;
	dprintf(out_fd_console, "PTY %s\n", name);
}

static double now_s(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv)
{
	const char *elf = NULL, *script_path = NULL, *distances = "0.5,0.5,0.5", *events_path = NULL;
	double temp_c = 20.0;
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		const char *v = (i + 1 < argc) ? argv[i + 1] : NULL;
#define NEED_VALUE()                                              \
	do {                                                          \
		if (!v) {                                                 \
			fprintf(stderr, "echo_sim: %s needs a value\n", a); \
			return 2;                                             \
		}                                                         \
		i++;                                                      \
	} while (0)
		if (!strcmp(a, "--script")) { NEED_VALUE(); script_path = v; }
		else if (!strcmp(a, "--distances")) { NEED_VALUE(); distances = v; }
		else if (!strcmp(a, "--loop")) script_loop = 1;
		else if (!strcmp(a, "--temp")) { NEED_VALUE(); temp_c = atof(v); }
		else if (!strcmp(a, "--latency-us")) { NEED_VALUE(); latency_us = atof(v); }
		else if (!strcmp(a, "--lines")) { NEED_VALUE(); max_lines = atol(v); }
		else if (!strcmp(a, "--seconds")) { NEED_VALUE(); max_seconds = atof(v); }
		else if (!strcmp(a, "--pty")) { pty_mode = 1; realtime = 1; }
		else if (!strcmp(a, "--realtime")) realtime = 1;
		else if (!strcmp(a, "--events")) { NEED_VALUE(); events_path = v; }
		else if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
			fprintf(stderr, "usage: echo_sim [--script FILE | --distances A,B,C] [--loop] [--temp C]\n"
					"                [--latency-us US] [--lines N] [--seconds S] [--pty] [--realtime]\n"
					"                [--events FILE] firmware.elf\n");
			return 0;
		}
		else if (a[0] == '-') { fprintf(stderr, "echo_sim: unknown option %s\n", a); return 2; }
		else elf = a;
	}
	if (!elf)
		die("no firmware ELF given (see --help)");
	if (script_path) {
		load_script(script_path);
	} else {
		char buf[256];
		snprintf(buf, sizeof buf, "%s", distances);
		char *tok[N_SENSORS];
		int n = 0;
		for (char *t = strtok(buf, ","); t && n < N_SENSORS; t = strtok(NULL, ","))
			tok[n++] = t;
		if (n != N_SENSORS)
			die("--distances needs three comma-separated values");
		add_row(parse_distance(tok[0], "--distances"), parse_distance(tok[1], "--distances"),
			parse_distance(tok[2], "--distances"));
	}
	sound_speed = 331.3 + 0.606 * temp_c;
	if (events_path && !(events = fopen(events_path, "w"))) {
		perror(events_path);
		return 2;
	}

	/* the UART owns stdout: keep the original stdout for it and send any
	 * chatter of the simulator (printf in libsimavr) to stderr */
	fflush(stdout);
	out_fd_console = dup(STDOUT_FILENO);
	if (out_fd_console < 0 || dup2(STDERR_FILENO, STDOUT_FILENO) < 0)
		die("cannot redirect stdout");
	out_fd = out_fd_console;

	elf_firmware_t fw;
	memset(&fw, 0, sizeof fw);
	if (elf_read_firmware(elf, &fw) != 0)
		die("cannot read the firmware ELF");
	/* an arduino-mk ELF carries no .mmcu section: it is an Uno */
	snprintf(fw.mmcu, sizeof fw.mmcu, "atmega328p");
	fw.frequency = FREQ;
	avr = avr_make_mcu_by_name(fw.mmcu);
	if (!avr)
		die("simavr has no atmega328p core");
	avr_init(avr);
	avr->log = 1; /* errors only */
	avr_load_firmware(avr, &fw);
	avr->frequency = FREQ;

	uint32_t uflags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &uflags);
	uflags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &uflags);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_byte, NULL);

	for (int i = 0; i < N_SENSORS; i++) {
		sensors[i].index = i;
		sensors[i].echo_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), ECHO_BIT[i]);
		avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), TRIG_BIT[i]), trigger_changed,
					&sensors[i]);
		avr_raise_irq(sensors[i].echo_irq, 0);
	}

	if (pty_mode)
		open_pty();
	signal(SIGINT, on_signal);
	signal(SIGTERM, on_signal);
	signal(SIGPIPE, SIG_IGN);

	const double t_start = now_s();
	int state = cpu_Running;
	unsigned long steps = 0;
	while (!stop_requested && state != cpu_Done && state != cpu_Crashed) {
		state = avr_run(avr);
		if ((++steps & 0x3FFF) == 0) {
			double sim_t = (double)avr->cycle / (double)FREQ;
			if (max_seconds >= 0 && sim_t >= max_seconds)
				break;
			if (realtime) {
				double ahead = sim_t - (now_s() - t_start);
				if (ahead > 0.002)
					usleep((useconds_t)(ahead * 1e6));
			}
		}
	}
	if (state == cpu_Crashed) {
		fprintf(stderr, "echo_sim: the firmware crashed\n");
		return 3;
	}
	if (events)
		fclose(events);
	return 0;
}
