/* A do-nothing ALSA sequencer, loaded with LD_PRELOAD by scripts/qtractor-clap-test.sh.
 *
 * Qtractor refuses to start its engines without an ALSA sequencer (snd_seq_open), and a VM or
 * container without the snd-seq kernel module has no /dev/snd/seq. These stubs stand in for the
 * calls that need a sequencer handle: every open succeeds, no client or port is ever found, no MIDI
 * event ever arrives, every event sent is dropped. Audio (JACK) is untouched.
 * Build: cc -shared -fPIC -O1 -o fakeseq.so qtractor-fakeseq.c   (Debian: libasound2-dev)
 */
#include <alsa/asoundlib.h>
#include <errno.h>
#include <poll.h>
#include <unistd.h>

static char fake_handle[4096];
static int never_readable[2] = {-1, -1};
static int next_port;

int snd_seq_open(snd_seq_t **h, const char *name, int streams, int mode)
{
    (void)name; (void)streams; (void)mode;
    if (never_readable[0] < 0 && pipe(never_readable))
        return -errno;
    *h = (snd_seq_t *)fake_handle;
    return 0;
}
int snd_seq_close(snd_seq_t *h) { (void)h; return 0; }
int snd_seq_set_client_name(snd_seq_t *h, const char *n) { (void)h; (void)n; return 0; }
int snd_seq_client_id(snd_seq_t *h) { (void)h; return 128; }
int snd_seq_create_simple_port(snd_seq_t *h, const char *n, unsigned int c, unsigned int t)
{
    (void)h; (void)n; (void)c; (void)t;
    return next_port++;
}
int snd_seq_delete_simple_port(snd_seq_t *h, int p) { (void)h; (void)p; return 0; }
int snd_seq_alloc_queue(snd_seq_t *h) { (void)h; return 0; }
int snd_seq_free_queue(snd_seq_t *h, int q) { (void)h; (void)q; return 0; }
int snd_seq_control_queue(snd_seq_t *h, int q, int t, int v, snd_seq_event_t *e)
{
    (void)h; (void)q; (void)t; (void)v; (void)e;
    return 0;
}
int snd_seq_drain_output(snd_seq_t *h) { (void)h; return 0; }
int snd_seq_drop_input(snd_seq_t *h) { (void)h; return 0; }
int snd_seq_drop_output(snd_seq_t *h) { (void)h; return 0; }
int snd_seq_event_input(snd_seq_t *h, snd_seq_event_t **e) { (void)h; *e = NULL; return -EAGAIN; }
int snd_seq_event_input_pending(snd_seq_t *h, int f) { (void)h; (void)f; return 0; }
int snd_seq_event_output(snd_seq_t *h, snd_seq_event_t *e) { (void)h; (void)e; return 0; }
int snd_seq_event_output_direct(snd_seq_t *h, snd_seq_event_t *e) { (void)h; (void)e; return 0; }
int snd_seq_get_any_client_info(snd_seq_t *h, int c, snd_seq_client_info_t *i)
{
    (void)h; (void)c; (void)i;
    return -ENOENT;
}
int snd_seq_get_any_port_info(snd_seq_t *h, int c, int p, snd_seq_port_info_t *i)
{
    (void)h; (void)c; (void)p; (void)i;
    return -ENOENT;
}
/* Qtractor reads its own ports back: that must succeed, or it closes the session's engines. */
int snd_seq_get_port_info(snd_seq_t *h, int p, snd_seq_port_info_t *i) { (void)h; (void)p; (void)i; return 0; }
int snd_seq_set_port_info(snd_seq_t *h, int p, snd_seq_port_info_t *i) { (void)h; (void)p; (void)i; return 0; }
int snd_seq_get_queue_status(snd_seq_t *h, int q, snd_seq_queue_status_t *s) { (void)h; (void)q; (void)s; return 0; }
int snd_seq_get_queue_tempo(snd_seq_t *h, int q, snd_seq_queue_tempo_t *t) { (void)h; (void)q; (void)t; return 0; }
int snd_seq_set_queue_tempo(snd_seq_t *h, int q, snd_seq_queue_tempo_t *t) { (void)h; (void)q; (void)t; return 0; }
int snd_seq_set_queue_timer(snd_seq_t *h, int q, snd_seq_queue_timer_t *t) { (void)h; (void)q; (void)t; return 0; }
int snd_seq_poll_descriptors_count(snd_seq_t *h, short e) { (void)h; (void)e; return 1; }
int snd_seq_poll_descriptors(snd_seq_t *h, struct pollfd *p, unsigned int n, short e)
{
    (void)h;
    if (n < 1)
        return 0;
    p[0].fd = never_readable[0];
    p[0].events = e;
    p[0].revents = 0;
    return 1;
}
int snd_seq_query_next_client(snd_seq_t *h, snd_seq_client_info_t *i) { (void)h; (void)i; return -ENOENT; }
int snd_seq_query_next_port(snd_seq_t *h, snd_seq_port_info_t *i) { (void)h; (void)i; return -ENOENT; }
int snd_seq_query_port_subscribers(snd_seq_t *h, snd_seq_query_subscribe_t *s) { (void)h; (void)s; return -ENOENT; }
int snd_seq_remove_events(snd_seq_t *h, snd_seq_remove_events_t *r) { (void)h; (void)r; return 0; }
int snd_seq_subscribe_port(snd_seq_t *h, snd_seq_port_subscribe_t *s) { (void)h; (void)s; return 0; }
int snd_seq_unsubscribe_port(snd_seq_t *h, snd_seq_port_subscribe_t *s) { (void)h; (void)s; return 0; }
