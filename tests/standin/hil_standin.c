/*
 * The stand-in Quanser card: a shared library that exports the HIL API calls the driver's Quanser
 * backend makes (src/hil/quanser/), with the C signatures of the Quanser HIL SDK's public headers
 * (hil.h, quanser_messages.h, quanser_types.h), written here from those declarations; nothing of
 * the SDK is copied or needed.
 *
 * It is a thin client: the card's state (the arm behind it, its encoders, outputs, digital lines
 * and watchdog) lives in the board process (examples/standin_board.rs), as a real card lives
 * outside the host's process, so that a killed driver leaves the board to expire its watchdog.
 * Each call is one request line on a Unix stream socket (path in FLEXJOINT_STANDIN_SOCKET) and
 * one answer line; the board records every call. The protocol is plain text (numbers as %.17g,
 * exact for a double) so that the board's log reads as the calls were made.
 *
 * Error codes are the stand-in's own (negative, as the API's are); msg_get_error_message gives
 * each its message, as the SDK's does for its codes.
 *
 * Built by tests/quanser.rs: gcc -shared -fPIC -O2 -o libhil_standin.so hil_standin.c
 */
#include <errno.h>
#include <stdarg.h>
#include <pthread.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

/* The public headers' types (quanser_types.h), declared here. */
typedef int t_error;
typedef int t_int;
typedef unsigned int t_uint;
typedef int t_int32;
typedef unsigned int t_uint32;
typedef double t_double;
typedef char t_boolean;
typedef int t_digital_state; /* enum tag_digital_state: LOW 0, HIGH 1, TRISTATE 2, NO_CHANGE 3 */

/* The card handle is opaque to the caller (hil.h: typedef struct tag_card * t_card). */
struct tag_card {
    int fd;
    pthread_mutex_t lock;
};
typedef struct tag_card *t_card;

#define EXPORT __attribute__((visibility("default")))

/* The stand-in's error codes; the board answers with the same numbers (standin_board.rs). */
enum {
    STANDIN_NO_BOARD = 1001,
    STANDIN_CARD_NOT_FOUND = 1002,
    STANDIN_CHANNEL = 1003,
    STANDIN_IO = 1004,
    STANDIN_WATCHDOG_EXPIRED = 1005,
    STANDIN_INVALID_CARD = 1006,
    STANDIN_INVALID_ARGUMENT = 1007,
    STANDIN_PROTOCOL = 1008,
    STANDIN_NOT_OUTPUT = 1009,
    STANDIN_WATCHDOG_TIMEOUT = 1010,
};

static const char *message_of(t_error code) {
    switch (-code) {
    case STANDIN_NO_BOARD:
        return "Unable to reach the card's driver (stand-in board process not running: "
               "FLEXJOINT_STANDIN_SOCKET names no listening board).";
    case STANDIN_CARD_NOT_FOUND:
        return "The specified card could not be found. Check that the card is plugged in, "
               "powered, and that the card type and identifier are right.";
    case STANDIN_CHANNEL:
        return "A channel number is out of range: the card does not have that channel.";
    case STANDIN_IO:
        return "An I/O error occurred communicating with the card (USB transfer failed).";
    case STANDIN_WATCHDOG_EXPIRED:
        return "The watchdog timer has expired. The outputs are in their expiration states "
               "until hil_watchdog_clear is called.";
    case STANDIN_INVALID_CARD:
        return "The card handle is not valid.";
    case STANDIN_INVALID_ARGUMENT:
        return "An argument is invalid (a null pointer or an inconsistent length).";
    case STANDIN_PROTOCOL:
        return "The card's driver gave an answer that cannot be read (stand-in protocol error).";
    case STANDIN_NOT_OUTPUT:
        return "A digital line written is not configured as an output.";
    case STANDIN_WATCHDOG_TIMEOUT:
        return "The watchdog timeout is out of range for this card.";
    default:
        return NULL;
    }
}

/* quanser_messages.h: fills buffer with the message of error_code (locale NULL: the default) and
 * returns its length. The header's msg_get_error_message is a macro for msg_get_error_messageA;
 * both names are exported. */
EXPORT t_error msg_get_error_message(const char *locale, t_error error_code, char *buffer,
                                     size_t buffer_size) {
    (void)locale;
    if (buffer == NULL || buffer_size == 0)
        return -STANDIN_INVALID_ARGUMENT;
    const char *m = message_of(error_code);
    int n;
    if (m != NULL)
        n = snprintf(buffer, buffer_size, "%s", m);
    else
        n = snprintf(buffer, buffer_size, "Unknown error %d.", -error_code);
    return n < 0 ? -STANDIN_INVALID_ARGUMENT : n;
}

EXPORT t_error msg_get_error_messageA(const char *locale, t_error error_code, char *buffer,
                                      size_t buffer_size) {
    return msg_get_error_message(locale, error_code, buffer, buffer_size);
}

/* One request line, one answer line. The answer starts with the call's result; values follow. */
static t_error round_trip(int fd, const char *request, char *answer, size_t cap) {
    size_t len = strlen(request), sent = 0;
    while (sent < len) {
        ssize_t k = send(fd, request + sent, len - sent, MSG_NOSIGNAL);
        if (k < 0 && errno == EINTR)
            continue;
        if (k <= 0)
            return -STANDIN_IO;
        sent += (size_t)k;
    }
    size_t got = 0;
    for (;;) {
        if (got + 1 >= cap)
            return -STANDIN_PROTOCOL;
        ssize_t k = recv(fd, answer + got, cap - 1 - got, 0);
        if (k < 0 && errno == EINTR)
            continue;
        if (k <= 0)
            return -STANDIN_IO;
        got += (size_t)k;
        if (answer[got - 1] == '\n')
            break;
    }
    answer[got - 1] = '\0';
    char *end;
    long r = strtol(answer, &end, 10);
    if (end == answer)
        return -STANDIN_PROTOCOL;
    return (t_error)r;
}

/* A growing request line. */
struct line {
    char buf[8192];
    size_t n;
    int overflow;
};

static void put(struct line *l, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

static void put(struct line *l, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    int k = vsnprintf(l->buf + l->n, sizeof l->buf - l->n, fmt, ap);
    va_end(ap);
    if (k < 0 || (size_t)k >= sizeof l->buf - l->n)
        l->overflow = 1;
    else
        l->n += (size_t)k;
}

static void put_uints(struct line *l, const t_uint32 *v, t_uint32 n) {
    put(l, " ");
    if (n == 0)
        put(l, "-");
    for (t_uint32 i = 0; i < n; i++)
        put(l, i ? ",%u" : "%u", v[i]);
}
static void put_ints(struct line *l, const t_int32 *v, t_uint32 n) {
    put(l, " ");
    if (n == 0)
        put(l, "-");
    for (t_uint32 i = 0; i < n; i++)
        put(l, i ? ",%d" : "%d", v[i]);
}
static void put_doubles(struct line *l, const t_double *v, t_uint32 n) {
    put(l, " ");
    if (n == 0)
        put(l, "-");
    for (t_uint32 i = 0; i < n; i++)
        put(l, i ? ",%.17g" : "%.17g", v[i]);
}
static void put_bools(struct line *l, const t_boolean *v, t_uint32 n) {
    put(l, " ");
    if (n == 0)
        put(l, "-");
    for (t_uint32 i = 0; i < n; i++)
        put(l, i ? ",%d" : "%d", v[i] ? 1 : 0);
}

/* Sends the line on the card and returns the result; the values after it are left in answer. */
static t_error call(t_card card, struct line *l, char *answer, size_t cap) {
    if (card == NULL)
        return -STANDIN_INVALID_CARD;
    if (l->overflow)
        return -STANDIN_INVALID_ARGUMENT;
    put(l, "\n");
    pthread_mutex_lock(&card->lock);
    t_error r = round_trip(card->fd, l->buf, answer, cap);
    pthread_mutex_unlock(&card->lock);
    return r;
}

static t_error simple(t_card card, struct line *l) {
    char answer[256];
    return call(card, l, answer, sizeof answer);
}

/* The values after the result, n of them, as doubles. */
static t_error parse_doubles(const char *answer, t_uint32 n, double *out) {
    const char *p = strchr(answer, ' ');
    for (t_uint32 i = 0; i < n; i++) {
        if (p == NULL)
            return -STANDIN_PROTOCOL;
        char *end;
        out[i] = strtod(p + 1, &end);
        if (end == p + 1)
            return -STANDIN_PROTOCOL;
        p = *end == ' ' ? end : NULL;
    }
    return 0;
}

EXPORT t_error hil_open(const char *card_type, const char *card_identifier, t_card *card) {
    if (card_type == NULL || card_identifier == NULL || card == NULL)
        return -STANDIN_INVALID_ARGUMENT;
    if (strpbrk(card_type, " \n") || strpbrk(card_identifier, " \n"))
        return -STANDIN_CARD_NOT_FOUND;
    const char *path = getenv("FLEXJOINT_STANDIN_SOCKET");
    if (path == NULL || strlen(path) >= sizeof(((struct sockaddr_un *)0)->sun_path))
        return -STANDIN_NO_BOARD;
    int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return -STANDIN_NO_BOARD;
    struct sockaddr_un addr;
    memset(&addr, 0, sizeof addr);
    addr.sun_family = AF_UNIX;
    strcpy(addr.sun_path, path);
    if (connect(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        close(fd);
        return -STANDIN_NO_BOARD;
    }
    struct tag_card *c = calloc(1, sizeof *c);
    if (c == NULL) {
        close(fd);
        return -STANDIN_INVALID_ARGUMENT;
    }
    c->fd = fd;
    pthread_mutex_init(&c->lock, NULL);
    struct line l = {0};
    put(&l, "open %s %s", card_type, card_identifier);
    t_error r = simple(c, &l);
    if (r < 0) {
        close(fd);
        pthread_mutex_destroy(&c->lock);
        free(c);
        return r;
    }
    *card = c;
    return 0;
}

EXPORT t_error hil_close(t_card card) {
    if (card == NULL)
        return -STANDIN_INVALID_CARD;
    struct line l = {0};
    put(&l, "close");
    t_error r = simple(card, &l);
    close(card->fd);
    pthread_mutex_destroy(&card->lock);
    free(card);
    return r < 0 ? r : 0;
}

EXPORT t_error hil_read_encoder(t_card card, const t_uint32 encoder_channels[],
                                t_uint32 num_channels, t_int32 buffer[]) {
    if (num_channels > 0 && (encoder_channels == NULL || buffer == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "read_encoder");
    put_uints(&l, encoder_channels, num_channels);
    char answer[4096];
    t_error r = call(card, &l, answer, sizeof answer);
    if (r < 0)
        return r;
    double v[64];
    if (num_channels > 64)
        return -STANDIN_INVALID_ARGUMENT;
    t_error p = parse_doubles(answer, num_channels, v);
    if (p < 0)
        return p;
    for (t_uint32 i = 0; i < num_channels; i++)
        buffer[i] = (t_int32)v[i];
    return r;
}

EXPORT t_error hil_read_analog(t_card card, const t_uint32 analog_channels[],
                               t_uint32 num_channels, t_double buffer[]) {
    if (num_channels > 0 && (analog_channels == NULL || buffer == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    if (num_channels > 64)
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "read_analog");
    put_uints(&l, analog_channels, num_channels);
    char answer[4096];
    t_error r = call(card, &l, answer, sizeof answer);
    if (r < 0)
        return r;
    t_error p = parse_doubles(answer, num_channels, buffer);
    return p < 0 ? p : r;
}

EXPORT t_error hil_read_digital(t_card card, const t_uint32 digital_lines[], t_uint32 num_lines,
                                t_boolean buffer[]) {
    if (num_lines > 0 && (digital_lines == NULL || buffer == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    if (num_lines > 64)
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "read_digital");
    put_uints(&l, digital_lines, num_lines);
    char answer[4096];
    t_error r = call(card, &l, answer, sizeof answer);
    if (r < 0)
        return r;
    double v[64];
    t_error p = parse_doubles(answer, num_lines, v);
    if (p < 0)
        return p;
    for (t_uint32 i = 0; i < num_lines; i++)
        buffer[i] = v[i] != 0.0;
    return r;
}

EXPORT t_error hil_write_analog(t_card card, const t_uint32 analog_channels[],
                                t_uint32 num_channels, const t_double buffer[]) {
    if (num_channels > 0 && (analog_channels == NULL || buffer == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "write_analog");
    put_uints(&l, analog_channels, num_channels);
    put_doubles(&l, buffer, num_channels);
    return simple(card, &l);
}

EXPORT t_error hil_write_digital(t_card card, const t_uint32 digital_lines[], t_uint32 num_lines,
                                 const t_boolean buffer[]) {
    if (num_lines > 0 && (digital_lines == NULL || buffer == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "write_digital");
    put_uints(&l, digital_lines, num_lines);
    put_bools(&l, buffer, num_lines);
    return simple(card, &l);
}

EXPORT t_error hil_set_encoder_counts(t_card card, const t_uint32 encoder_channels[],
                                      t_uint32 num_channels, const t_int32 buffer[]) {
    if (num_channels > 0 && (encoder_channels == NULL || buffer == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "set_encoder_counts");
    put_uints(&l, encoder_channels, num_channels);
    put_ints(&l, buffer, num_channels);
    return simple(card, &l);
}

EXPORT t_error hil_set_digital_directions(t_card card, const t_uint32 digital_inputs[],
                                          t_uint32 num_digital_inputs,
                                          const t_uint32 digital_outputs[],
                                          t_uint32 num_digital_outputs) {
    if ((num_digital_inputs > 0 && digital_inputs == NULL) ||
        (num_digital_outputs > 0 && digital_outputs == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "set_digital_directions");
    put_uints(&l, digital_inputs, num_digital_inputs);
    put_uints(&l, digital_outputs, num_digital_outputs);
    return simple(card, &l);
}

EXPORT t_error hil_watchdog_set_analog_expiration_state(t_card card, const t_uint channels[],
                                                        t_uint num_channels,
                                                        const t_double voltages[]) {
    if (num_channels > 0 && (channels == NULL || voltages == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "watchdog_set_analog_expiration_state");
    put_uints(&l, channels, num_channels);
    put_doubles(&l, voltages, num_channels);
    return simple(card, &l);
}

EXPORT t_error hil_watchdog_set_digital_expiration_state(t_card card, const t_uint channels[],
                                                         t_uint num_channels,
                                                         const t_digital_state states[]) {
    if (num_channels > 0 && (channels == NULL || states == NULL))
        return -STANDIN_INVALID_ARGUMENT;
    struct line l = {0};
    put(&l, "watchdog_set_digital_expiration_state");
    put_uints(&l, channels, num_channels);
    put_ints(&l, states, num_channels);
    return simple(card, &l);
}

EXPORT t_error hil_watchdog_start(t_card card, t_double timeout) {
    struct line l = {0};
    put(&l, "watchdog_start %.17g", timeout);
    return simple(card, &l);
}

/* 1: reloaded before expiry; 0: it had expired; negative: an error (hil.h). */
EXPORT t_error hil_watchdog_reload(t_card card) {
    struct line l = {0};
    put(&l, "watchdog_reload");
    return simple(card, &l);
}

EXPORT t_error hil_watchdog_stop(t_card card) {
    struct line l = {0};
    put(&l, "watchdog_stop");
    return simple(card, &l);
}

EXPORT t_error hil_watchdog_clear(t_card card) {
    struct line l = {0};
    put(&l, "watchdog_clear");
    return simple(card, &l);
}

/* 1: expired; 0: not; negative: an error (hil.h). */
EXPORT t_error hil_watchdog_is_expired(t_card card) {
    struct line l = {0};
    put(&l, "watchdog_is_expired");
    return simple(card, &l);
}
