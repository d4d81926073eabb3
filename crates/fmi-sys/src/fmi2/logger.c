/* The FMI 2.0 logger callback an importer hands to its FMUs. FMI 2.0 makes it printf-style
 * (variadic), which stable Rust cannot define; this formats the message and passes the text to
 * Rust (logger.rs), which forwards it to the `log` facade. Types as in fmi2FunctionTypes.h:
 * fmi2ComponentEnvironment is void *, fmi2String const char *, fmi2Status a C enum. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

void callback_log(void *env, const char *instance, int status, const char *category,
                             const char *text);

void callback_logger_handler(void *env, const char *instance, int status, const char *category,
                             const char *message, ...) {
  va_list args;
  va_start(args, message);
  int n = vsnprintf(NULL, 0, message, args);
  va_end(args);
  if (n < 0) {
    callback_log(env, instance, status, category, message);
    return;
  }
  char *text = malloc((size_t)n + 1);
  if (text == NULL) {
    callback_log(env, instance, status, category, message);
    return;
  }
  va_start(args, message);
  vsnprintf(text, (size_t)n + 1, message, args);
  va_end(args);
  callback_log(env, instance, status, category, text);
  free(text);
}
