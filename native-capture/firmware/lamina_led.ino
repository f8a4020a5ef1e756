// lamina_led.ino — minimal LED controller firmware for the Lamina capture rig.
//
// Speaks the protocol of shared/spec/leds.md on the USB serial port:
//   115200 baud, 8N1, no flow control; ASCII lines ending in '\n' ('\r' ignored);
//   one reply line per request, immediately.
//     ID?      -> LAMINA-LED <version> <channel-count>
//     ON <n>   -> OK        (channel n on, every other channel off)
//     OFF      -> OK        (all off)
//     STATE?   -> ON <n> | OFF
//     other    -> ERR <reason>   (nothing changes)
//
// Each channel drives one chip-on-board LED through a logic-level MOSFET or a
// constant-current driver's enable input (see native-capture/README.md, "Wiring").
// All channels are off at power-up and reset, and a watchdog-free safety timeout
// switches everything off if the host goes quiet for SAFETY_TIMEOUT_MS while a light is
// on (a crashed or unplugged host never leaves a LED burning).

const char VERSION[] = "1.0";
// Output pins, channel 0 first. Avoid 0/1 (serial) and 13 (the on-board LED blinks
// during boot on many boards).
const uint8_t PINS[] = {2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12};
const uint8_t N_CHANNELS = sizeof(PINS) / sizeof(PINS[0]);
// HIGH switches a channel on (set to LOW for active-low drivers).
const uint8_t ON_LEVEL = HIGH;
const unsigned long SAFETY_TIMEOUT_MS = 120000UL;

int lit = -1;                 // channel that is on, -1 = none
unsigned long lastRequestMs = 0;
char line[32];
uint8_t len = 0;
bool overflow = false;

void allOff() {
  for (uint8_t i = 0; i < N_CHANNELS; i++) {
    digitalWrite(PINS[i], ON_LEVEL == HIGH ? LOW : HIGH);
  }
  lit = -1;
}

void setup() {
  for (uint8_t i = 0; i < N_CHANNELS; i++) {
    pinMode(PINS[i], OUTPUT);
  }
  allOff();
  Serial.begin(115200);
}

// Parses a non-negative decimal channel number; -1 if malformed.
long parseChannel(const char *s) {
  if (*s == '\0') return -1;
  long n = 0;
  for (; *s; s++) {
    if (*s < '0' || *s > '9' || n > 1000) return -1;
    n = n * 10 + (*s - '0');
  }
  return n;
}

void handle(const char *req) {
  if (strcmp(req, "ID?") == 0) {
    Serial.print("LAMINA-LED ");
    Serial.print(VERSION);
    Serial.print(' ');
    Serial.println(N_CHANNELS);       // println ends with "\r\n": hosts accept it
  } else if (strcmp(req, "OFF") == 0) {
    allOff();
    Serial.println("OK");
  } else if (strcmp(req, "STATE?") == 0) {
    if (lit < 0) {
      Serial.println("OFF");
    } else {
      Serial.print("ON ");
      Serial.println(lit);
    }
  } else if (strncmp(req, "ON ", 3) == 0) {
    long n = parseChannel(req + 3);
    if (n < 0 || n >= N_CHANNELS) {
      Serial.println("ERR bad channel");
    } else {
      allOff();
      digitalWrite(PINS[n], ON_LEVEL);
      lit = (int)n;
      Serial.println("OK");
    }
  } else {
    Serial.println("ERR unknown request");
  }
}

void loop() {
  while (Serial.available() > 0) {
    char c = (char)Serial.read();
    if (c == '\r') continue;
    if (c == '\n') {
      line[len] = '\0';
      lastRequestMs = millis();
      if (overflow) {
        Serial.println("ERR line too long");
      } else {
        handle(line);
      }
      len = 0;
      overflow = false;
    } else if (len < sizeof(line) - 1) {
      line[len++] = c;
    } else {
      overflow = true;
    }
  }
  if (lit >= 0 && millis() - lastRequestMs > SAFETY_TIMEOUT_MS) {
    allOff();
  }
}
