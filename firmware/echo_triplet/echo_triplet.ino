// echo_triplet: read three HC-SR04 echo sensors (a sensor triplet) and
// stream one framed line per measurement cycle at 115200 baud.
//
// Wiring (Arduino Uno, see ../README.md):
//   sensor A: TRIG -> D2, ECHO -> D3
//   sensor B: TRIG -> D4, ECHO -> D5
//   sensor C: TRIG -> D6, ECHO -> D7
//
// Line format (see ../README.md and planner/sensing/protocol.py):
//   $ECHO,<seq>,<millis>,<ta_us>,<tb_us>,<tc_us>,<status>*<CC>\r\n
// CC is the CRC-8/SMBUS (poly 0x07, init 0) of the bytes between '$' and '*'.
//
// The sensors are fired one after another, never together: a sensor is
// triggered only after the previous one's echo has ended (or timed out) and
// a guard time has passed, so that no sensor hears another one's burst.

#include <Arduino.h>
#include <stdio.h>

static const uint8_t N_SENSORS = 3;
static const uint8_t TRIG_PIN[N_SENSORS] = {2, 4, 6};
static const uint8_t ECHO_PIN[N_SENSORS] = {3, 5, 7};

// An HC-SR04 raises ECHO a few hundred us after the trigger; allow 3 ms.
static const unsigned long ECHO_START_TIMEOUT_US = 3000UL;
// Longest echo accepted: 30 ms (5.1 m at 20 C; the span ends at 4 m).
// Must match planner/sensing/protocol.py ECHO_TIMEOUT_US.
static const unsigned long ECHO_TIMEOUT_US = 30000UL;
// With no echo an HC-SR04 holds ECHO high ~38 ms: wait at most this long for it to drop.
static const unsigned long ECHO_RELEASE_US = 15000UL;
// Quiet time between two sensors so the previous burst's late echoes die out.
static const unsigned long GUARD_US = 10000UL;

static uint32_t seq = 0;

static uint8_t crc8_update(uint8_t crc, uint8_t byte) {
  crc ^= byte;
  for (uint8_t i = 0; i < 8; ++i) {
    crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
  }
  return crc;
}

// Fire sensor i and measure its echo pulse. Returns the width in us as the
// difference of two micros() readings (4 us resolution at 16 MHz), or 0 on
// timeout (no pulse, or a pulse longer than ECHO_TIMEOUT_US).
static uint16_t measure(uint8_t i) {
  const uint8_t trig = TRIG_PIN[i];
  const uint8_t echoBit = digitalPinToBitMask(ECHO_PIN[i]);
  volatile uint8_t *echoIn = portInputRegister(digitalPinToPort(ECHO_PIN[i]));

  digitalWrite(trig, LOW);
  delayMicroseconds(2);
  digitalWrite(trig, HIGH);
  delayMicroseconds(10);  // HC-SR04 needs a >= 10 us trigger pulse
  digitalWrite(trig, LOW);

  // Tight polling loops: the pin is read every few cycles and micros() is
  // called only every 256 polls (for the timeouts), so an edge is seen well
  // within a microsecond and the width's error is the 4 us tick of micros().
  const unsigned long t0 = micros();
  uint8_t spin = 0;
  while (!(*echoIn & echoBit)) {
    if (++spin == 0 && micros() - t0 > ECHO_START_TIMEOUT_US) return 0;
  }
  const unsigned long rise = micros();
  unsigned long fall;
  spin = 0;
  while (*echoIn & echoBit) {
    if (++spin == 0 && micros() - rise > ECHO_TIMEOUT_US) {
      // timed out: let the sensor release its echo line before going on
      while ((*echoIn & echoBit) && (micros() - rise < ECHO_TIMEOUT_US + ECHO_RELEASE_US)) {
      }
      return 0;
    }
  }
  fall = micros();
  const unsigned long width = fall - rise;
  if (width == 0 || width > ECHO_TIMEOUT_US) return 0;
  return (uint16_t)width;
}

void setup() {
  Serial.begin(115200);
  for (uint8_t i = 0; i < N_SENSORS; ++i) {
    pinMode(TRIG_PIN[i], OUTPUT);
    digitalWrite(TRIG_PIN[i], LOW);
    pinMode(ECHO_PIN[i], INPUT);
  }
}

void loop() {
  const unsigned long stamp = millis();
  uint16_t width[N_SENSORS];
  uint8_t status = 0;
  for (uint8_t i = 0; i < N_SENSORS; ++i) {
    width[i] = measure(i);
    if (width[i] == 0) status |= (uint8_t)(1u << i);
    const unsigned long quiet = micros();
    while (micros() - quiet < GUARD_US) {
    }
  }

  char payload[64];
  snprintf(payload, sizeof payload, "ECHO,%lu,%lu,%u,%u,%u,%u", (unsigned long)seq, stamp,
           (unsigned)width[0], (unsigned)width[1], (unsigned)width[2], (unsigned)status);
  uint8_t crc = 0;
  for (const char *p = payload; *p; ++p) crc = crc8_update(crc, (uint8_t)*p);
  char tail[8];
  snprintf(tail, sizeof tail, "*%02X\r\n", (unsigned)crc);

  Serial.write('$');
  Serial.write(payload);
  Serial.write(tail);
  // Wait until the line is out: no UART interrupt may delay the detection of
  // an echo edge in the next cycle (only Timer0's overflow interrupt remains).
  Serial.flush();
  ++seq;
}
