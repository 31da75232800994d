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
 * Live mode (--live FD_IN,FD_OUT, hardware in the loop): no script; the
 * distance of every trigger is asked of a controlling process on a control
 * channel, a pair of inherited file descriptors (text lines):
 *
 *   harness -> controller (FD_OUT)
 *     Q <sensor> <t_us>   sensor 0/1/2 (A/B/C) was triggered, the trigger
 *                         pulse ended at simulated time t_us (us, exact:
 *                         4 decimals of a 62.5 ns cycle); the simulation is
 *                         now blocked until the answer arrives
 *     L <t_us>            the k-th line of the UART (up to its k-th '\n')
 *                         has been sent completely: its last byte left the
 *                         transmitter (TXC) at t_us
 *   controller -> harness (FD_IN)
 *     A <metres>          the distance the sensor measures now (finite, >= 0)
 *     A -                 no echo
 *
 * The UART stays on stdout, byte for byte what the firmware sends. The
 * simulation runs as fast as it can, in lock-step with the controller:
 * simulated time stands still while a query waits for its answer. The
 * harness ends (exit status 0) when FD_IN reaches end of file or FD_OUT is
 * closed by the reader, on SIGTERM/SIGINT, or at --seconds/--lines.
 *
 * Real-time live mode (--live FD_IN,FD_OUT --realtime): the same channel,
 * except that the harness first waits for a line "G" on FD_IN (go: board
 * time 0, the reset, is when it arrives), and that simulated time is paced
 * to the wall clock since then
 * (times --time-scale): the simulation sleeps whenever it is ahead (checked
 * every 1024 instructions and before every Q and L line is sent, so no line
 * leaves before its board time has come on the wall clock) and runs flat out
 * when behind, catching up. A query still freezes simulated time, only for
 * as long as its answer takes; that time is lag to catch up. Every
 * --report-ms of simulated time, and once at the end, the harness sends
 *
 *     T <t_us> <lag_us> <max_lag_us> <max_wait_us>
 *
 * board time, how far board time is behind the paced wall clock now and at
 * most so far (us of board time, >= 0), and the longest wall time a query
 * waited for its answer (us); a summary goes to stderr at the end.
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
 *   --time-scale S       with --realtime: board time runs at S times the wall clock (default 1;
 *                        S < 1 is slow motion)
 *   --report-ms MS       with --live --realtime: board time between two T lines (default 100)
 *   --events FILE        log every echo pulse produced (sensor, row, width in cycles;
 *                        row -1 in live mode)
 *   --live FD_IN,FD_OUT  live mode (see above); excludes --script, --distances,
 *                        --loop and --pty (with --realtime: real-time live mode)
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_interrupts.h"
#include "sim_irq.h"

#define N_SENSORS 3
#define FREQ 16000000UL
#define NO_ECHO (-1.0)
#define NO_ECHO_WIDTH_US 38000.0
#define CYCLES_PER_US (FREQ / 1000000UL)
#define MIN_TRIGGER_CYCLES (10 * CYCLES_PER_US)
/* "USART, Tx Complete" (USART_TX_vect_num) of the ATmega328P */
#define UART_TX_COMPLETE_VECTOR 20
#define CTL_LINE_MAX 128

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
/* live mode: the control channel */
static int live;
static int ctl_in = -1, ctl_out = -1;
static char ctl_buf[CTL_LINE_MAX];
static size_t ctl_len;
static int line_pending; /* a '\n' went to the UART, its TXC not yet seen */
/* real-time pacing (--realtime): board time may not run ahead of time_scale * (wall - t_start) */
static double time_scale = 1.0;
static double t_start;         /* wall clock (CLOCK_MONOTONIC) at the start of the run, s */
static double lag_now;         /* board time behind the paced wall clock at the last check, s */
static double lag_max;         /* ... the largest so far, s */
static double wait_max;        /* longest wall time a query waited for its answer, s */
static double wait_total;      /* wall time all queries waited, s */
static long n_queries;
static double report_s = 0.1;  /* board time between two T lines, s */
static avr_cycle_count_t next_report; /* cycle of the next T line */

static double now_s(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Sleep until the wall clock reads `when` (CLOCK_MONOTONIC, s); a signal cuts it short. */
static void sleep_until(double when)
{
	struct timespec ts;
	ts.tv_sec = (time_t)when;
	ts.tv_nsec = (long)((when - (double)ts.tv_sec) * 1e9);
	if (ts.tv_nsec >= 1000000000L) {
		ts.tv_sec++;
		ts.tv_nsec -= 1000000000L;
	}
	while (!stop_requested && clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
		;
}

/* Real-time pacing: when board time is ahead of the (scaled) wall clock since
 * the start, sleep until the wall clock has caught up; then note how far
 * board time is behind (the lag; the simulation runs flat out until it has
 * caught up). */
static void pace(void)
{
	double sim_t = (double)avr->cycle / (double)FREQ;
	double due = t_start + sim_t / time_scale; /* wall time at which board time sim_t is due */
	double now = now_s();
	if (now < due) {
		sleep_until(due);
		now = now_s();
	}
	lag_now = (now - t_start) * time_scale - sim_t;
	if (lag_now < 0.0)
		lag_now = 0.0; /* only when a signal cut the sleep short: the run ends */
	if (lag_now > lag_max)
		lag_max = lag_now;
}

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

/* ---- live mode: the control channel ---------------------------------- */

/* A cycle count as microseconds with 4 decimals (exact at 16 cycles per us). */
static void format_time_us(char *buf, size_t n, avr_cycle_count_t cycle)
{
	snprintf(buf, n, "%llu.%04u", (unsigned long long)(cycle / CYCLES_PER_US),
		 (unsigned)((cycle % CYCLES_PER_US) * 10000 / CYCLES_PER_US));
}

/* Send one control line; a reader gone (EPIPE) or a stop request ends the run. 0 when sent. */
static int ctl_send(const char *line)
{
	size_t n = strlen(line);
	while (n > 0) {
		ssize_t w = write(ctl_out, line, n);
		if (w < 0) {
			if (errno == EINTR && !stop_requested)
				continue;
			stop_requested = 1;
			return -1;
		}
		line += w;
		n -= (size_t)w;
	}
	return 0;
}

/* Block until a whole line arrives on FD_IN; it is copied (without '\n') to
 * line[CTL_LINE_MAX]. Returns 0, or -1 at end of file or on SIGTERM/SIGINT
 * (the run ends). The signals are blocked except inside ppoll, so none can
 * slip in between the check of stop_requested and the wait. */
static int ctl_read_line(char *line)
{
	sigset_t block, old;
	sigemptyset(&block);
	sigaddset(&block, SIGTERM);
	sigaddset(&block, SIGINT);
	sigprocmask(SIG_BLOCK, &block, &old);
	int rc = -1;
	while (!stop_requested) {
		char *nl = memchr(ctl_buf, '\n', ctl_len);
		if (nl) {
			size_t len = (size_t)(nl - ctl_buf);
			memcpy(line, ctl_buf, len);
			line[len] = '\0';
			ctl_len -= len + 1;
			memmove(ctl_buf, nl + 1, ctl_len);
			rc = 0;
			break;
		}
		if (ctl_len == sizeof ctl_buf)
			die("control line too long");
		struct pollfd pfd = {.fd = ctl_in, .events = POLLIN};
		if (ppoll(&pfd, 1, NULL, &old) < 0) {
			if (errno == EINTR)
				continue;
			die("poll on the control channel failed");
		}
		ssize_t got = read(ctl_in, ctl_buf + ctl_len, sizeof ctl_buf - ctl_len);
		if (got < 0) {
			if (errno == EINTR || errno == EAGAIN)
				continue;
			die("cannot read the control channel");
		}
		if (got == 0) {
			stop_requested = 1; /* end of file: the controller is gone */
			break;
		}
		ctl_len += (size_t)got;
	}
	sigprocmask(SIG_SETMASK, &old, NULL);
	return rc;
}

/* "A <metres>" (finite, >= 0) or "A -" (no echo); anything else is fatal. */
static double parse_answer(const char *line)
{
	if (line[0] == 'A' && line[1] == ' ') {
		const char *v = line + 2;
		if (strcmp(v, "-") == 0)
			return NO_ECHO;
		char *end = NULL;
		double d = strtod(v, &end);
		if (end != v && *end == '\0' && isfinite(d) && d >= 0.0)
			return d;
	}
	fprintf(stderr, "echo_sim: bad answer '%s' on the control channel (expected 'A <metres>' or 'A -')\n", line);
	exit(2);
}

/* Ask the controller what sensor s measures now (simulated time stands
 * still meanwhile). 0 with *dist set (a distance or NO_ECHO), or -1 when
 * the run is to end. */
static int live_query(const sensor_t *s, double *dist)
{
	char t[32], msg[64], line[CTL_LINE_MAX];
	if (realtime)
		pace(); /* not before its time */
	format_time_us(t, sizeof t, avr->cycle);
	snprintf(msg, sizeof msg, "Q %d %s\n", s->index, t);
	double asked = realtime ? now_s() : 0.0;
	if (ctl_send(msg) != 0 || ctl_read_line(line) != 0)
		return -1;
	if (realtime) {
		double waited = now_s() - asked;
		wait_total += waited;
		if (waited > wait_max)
			wait_max = waited;
	}
	n_queries++;
	*dist = parse_answer(line);
	return 0;
}

/* Real-time live mode: "T <t_us> <lag_us> <max_lag_us> <max_wait_us>" (see the top). */
static void send_report(void)
{
	char t[32], msg[128];
	format_time_us(t, sizeof t, avr->cycle);
	snprintf(msg, sizeof msg, "T %s %.1f %.1f %.1f\n", t, lag_now * 1e6, lag_max * 1e6, wait_max * 1e6);
	ctl_send(msg);
}

/* While the firmware runs nothing may arrive on FD_IN: end of file ends the
 * run, anything else is a protocol error. */
static void ctl_check_idle(void)
{
	struct pollfd pfd = {.fd = ctl_in, .events = POLLIN};
	if (poll(&pfd, 1, 0) <= 0)
		return;
	if (pfd.revents & POLLIN) {
		char c;
		ssize_t got = read(ctl_in, &c, 1);
		if (got == 0)
			stop_requested = 1;
		else if (got > 0)
			die("unexpected input on the control channel (no query is pending)");
	} else if (pfd.revents & (POLLHUP | POLLERR | POLLNVAL)) {
		stop_requested = 1;
	}
}

/* The TXC flag was raised: the byte in the transmitter is out. After a '\n'
 * that completes the line: report it. */
static void tx_complete(struct avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	(void)param;
	if (!value || !line_pending)
		return;
	line_pending = 0;
	char t[32], msg[48];
	if (realtime)
		pace(); /* the line is not out before its time */
	format_time_us(t, sizeof t, avr->cycle);
	snprintf(msg, sizeof msg, "L %s\n", t);
	ctl_send(msg);
	lines_out++;
	if (max_lines >= 0 && lines_out >= max_lines)
		stop_requested = 1;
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
	long row = -1;
	double dist;
	if (live) {
		if (live_query(s, &dist) != 0)
			return; /* the controller is gone or a stop was requested: the run ends */
	} else {
		dist = row_distance(s, &row);
	}
	double width_s = dist == NO_ECHO ? NO_ECHO_WIDTH_US * 1e-6 : 2.0 * dist / sound_speed;
	if (live && width_s > NO_ECHO_WIDTH_US * 1e-6)
		width_s = NO_ECHO_WIDTH_US * 1e-6; /* an HC-SR04 gives up after 38 ms */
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
			if (errno == EINTR && !stop_requested)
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
	if (c == '\n' && live) {
		line_pending = 1; /* counted and reported once sent (tx_complete) */
	} else if (c == '\n') {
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

int main(int argc, char **argv)
{
	const char *elf = NULL, *script_path = NULL, *distances = "0.5,0.5,0.5", *events_path = NULL;
	const char *live_fds = NULL;
	int distances_given = 0, scale_given = 0, report_given = 0;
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
		else if (!strcmp(a, "--distances")) { NEED_VALUE(); distances = v; distances_given = 1; }
		else if (!strcmp(a, "--loop")) script_loop = 1;
		else if (!strcmp(a, "--temp")) { NEED_VALUE(); temp_c = atof(v); }
		else if (!strcmp(a, "--latency-us")) { NEED_VALUE(); latency_us = atof(v); }
		else if (!strcmp(a, "--lines")) { NEED_VALUE(); max_lines = atol(v); }
		else if (!strcmp(a, "--seconds")) { NEED_VALUE(); max_seconds = atof(v); }
		else if (!strcmp(a, "--pty")) { pty_mode = 1; realtime = 1; }
		else if (!strcmp(a, "--realtime")) realtime = 1;
		else if (!strcmp(a, "--time-scale")) { NEED_VALUE(); time_scale = atof(v); scale_given = 1; }
		else if (!strcmp(a, "--report-ms")) { NEED_VALUE(); report_s = atof(v) * 1e-3; report_given = 1; }
		else if (!strcmp(a, "--events")) { NEED_VALUE(); events_path = v; }
		else if (!strcmp(a, "--live")) { NEED_VALUE(); live_fds = v; }
		else if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
			fprintf(stderr, "usage: echo_sim [--script FILE | --distances A,B,C] [--loop] [--temp C]\n"
					"                [--latency-us US] [--lines N] [--seconds S] [--pty] [--realtime]\n"
					"                [--events FILE] firmware.elf\n"
					"       echo_sim --live FD_IN,FD_OUT [--realtime [--time-scale S] [--report-ms MS]]\n"
					"                [--temp C] [--latency-us US] [--lines N] [--seconds S] [--events FILE]\n"
					"                firmware.elf\n");
			return 0;
		}
		else if (a[0] == '-') { fprintf(stderr, "echo_sim: unknown option %s\n", a); return 2; }
		else elf = a;
	}
	if (!elf)
		die("no firmware ELF given (see --help)");
	if (scale_given && (!realtime || !(time_scale > 0.0) || !isfinite(time_scale)))
		die("--time-scale needs --realtime and a positive factor");
	if (report_given && (!live_fds || !realtime || !(report_s > 0.0) || !isfinite(report_s)))
		die("--report-ms needs --live, --realtime and a positive interval");
	if (live_fds) {
		if (script_path || distances_given || script_loop || pty_mode)
			die("--live excludes --script, --distances, --loop and --pty");
		char *end = NULL;
		long in = strtol(live_fds, &end, 10), out = -1;
		if (end != live_fds && *end == ',') {
			const char *o = end + 1;
			out = strtol(o, &end, 10);
			if (end == o || *end != '\0')
				out = -1;
		}
		if (in < 0 || out < 0 || in > 65535 || out > 65535)
			die("--live needs two file descriptors FD_IN,FD_OUT");
		ctl_in = (int)in;
		ctl_out = (int)out;
		if (fcntl(ctl_in, F_GETFD) < 0 || fcntl(ctl_out, F_GETFD) < 0)
			die("--live: a control file descriptor is not open");
		live = 1;
		add_row(NO_ECHO, NO_ECHO, NO_ECHO); /* unused: every distance is asked for */
	} else if (script_path) {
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
	setvbuf(stdout, NULL, _IOLBF, 0); /* line by line: a killed harness keeps its last words */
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
	/* INT0/INT1 share PD2/PD3 (trigger and echo of sensor A). Out of reset their sense
	 * control selects "low level", and simavr then polls both pins every cycle while they
	 * are low, enabled or not (half of the simulation's time). The firmware never enables
	 * an external interrupt (EIMSK stays 0), so the polls change nothing it can see:
	 * turn them off (the simulated board runs about twice as fast). */
	avr_extint_set_strict_lvl_trig(avr, 0, 0);
	avr_extint_set_strict_lvl_trig(avr, 1, 0);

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

	if (live) {
		avr_irq_t *txc = avr_get_interrupt_irq(avr, UART_TX_COMPLETE_VECTOR);
		if (!txc)
			die("simavr has no UART TX-complete interrupt");
		avr_irq_register_notify(txc + AVR_INT_IRQ_PENDING, tx_complete, NULL);
	}

	if (pty_mode)
		open_pty();
	/* no SA_RESTART: a signal interrupts a blocking write or wait */
	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_signal;
	sigemptyset(&sa.sa_mask);
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
	signal(SIGPIPE, SIG_IGN);

	if (realtime && live) {
		/* board time 0 is when the controller says go: the harnesses of several boards are
		 * started beforehand and set off together */
		char line[CTL_LINE_MAX];
		if (ctl_read_line(line) != 0)
			return 0; /* the controller is gone (or a stop was requested) before the start */
		if (strcmp(line, "G") != 0) {
			fprintf(stderr, "echo_sim: expected 'G' to start on the control channel, got '%s'\n", line);
			return 2;
		}
	}
	t_start = now_s();
	next_report = (avr_cycle_count_t)(report_s * (double)FREQ);
	int state = cpu_Running;
	unsigned long steps = 0;
	while (!stop_requested && state != cpu_Done && state != cpu_Crashed) {
		state = avr_run(avr);
		++steps;
		if (realtime && (steps & 0x3FF) == 0) {
			pace();
			if (live && avr->cycle >= next_report) {
				send_report();
				next_report += (avr_cycle_count_t)(report_s * (double)FREQ);
			}
		}
		if ((steps & 0x3FFF) == 0) {
			double sim_t = (double)avr->cycle / (double)FREQ;
			if (max_seconds >= 0 && sim_t >= max_seconds)
				break;
			if (live)
				ctl_check_idle();
		}
	}
	if (realtime && live) {
		double wall = now_s() - t_start;
		if (!stop_requested)
			pace();
		send_report(); /* the last word; lost when the reader is gone */
		fprintf(stderr,
			"echo_sim: real time: board %.3f s in %.3f s of wall time (scale %g), lag max %.3f ms "
			"(at the end %.3f ms); %ld queries waited %.3f ms at most, %.3f ms in all\n",
			(double)avr->cycle / (double)FREQ, wall, time_scale, lag_max * 1e3, lag_now * 1e3, n_queries,
			wait_max * 1e3, wait_total * 1e3);
	}
	if (state == cpu_Crashed) {
		fprintf(stderr, "echo_sim: the firmware crashed\n");
		return 3;
	}
	if (events)
		fclose(events);
	return 0;
}
