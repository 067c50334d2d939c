/* A short-stack wide-BVH traversal with a restart trail, in C, over the arrays the property
 * harness hands an implementation (the layout: properties/protocol.py). It is the worked
 * example of docs/byo-traversal.md: a C++ or CUDA model of the same algorithm plugs in the
 * same way, through properties/c_abi/__init__.py.
 *
 * Two entry points: trace(), R(k) for k >= 0 and F for k < 0 (the same loop with a stack
 * that cannot overflow, so it never restarts), and trace_batch(), many trees in one call
 * (the protocol's trace_batch: a loop over trace() on this side). Float32 arithmetic of
 * its own: Moller-Trumbore triangles (not watertight), a slab test whose far distance is inflated by 1 + 2 gamma(3),
 * and the own-box rule that keeps restarts sound: a triangle hit counts only where the ray is
 * inside the triangle's bounding box, with t clamped into it, so every box holding the
 * triangle is entered up to that t and the cull test never drops the child with the best hit.
 *
 * Build: cc -O2 -std=c99 -ffp-contract=off -shared -fPIC short_stack.c -o libshortstack.so
 * (-ffp-contract=off: R(k) and F must round every product the same way, so no FMA contraction
 * that the compiler may apply differently at different call sites.)
 */

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { EMPTY = 0, NODE = 1, LEAF = 2 };
enum { CULL_NONE = 0, CULL_DISTANCE = 1 };
enum { CLOSEST = 0, ANY = 1, ALL = 2 };
#define MAX_WIDTH 16
#define MAX_LEVELS 257

typedef struct {           /* the BVH: row-major numpy arrays, see properties/protocol.py */
    int32_t nodes, width, depth;
    const int8_t *kind;    /* [nodes][width] */
    const int32_t *index;  /* [nodes][width] NODE: child row; LEAF: first triangle row */
    const int32_t *count;  /* [nodes][width] LEAF: triangles */
    const float *lo, *hi;  /* [nodes][width][3] */
    const float *tri;      /* [P][3][3] */
    const int32_t *prim;   /* [P] */
} bvh_t;

typedef struct {           /* per-ray answers, arrays of n_rays (leaves: [n_rays][leaf_cap]) */
    float *t;
    int32_t *prim, *leaves, leaf_cap, *n_leaves, *steps, *restarts, *max_stack, *n_hits;
    int8_t *exhausted;
} out_t;

typedef struct { int32_t kind, index, count; } ref_t;            /* what is visited next */
typedef struct { ref_t ref; int32_t last; float dist; } entry_t;  /* a short-stack entry */
typedef struct { float entry; int32_t slot; ref_t ref; } child_t;

typedef struct {
    float o[3], d[3], inv[3], tmin, tmax;
    int neg[3];
} ray_t;

static const float GAMMA3 = 3.0f * 5.9604645e-08f / (1.0f - 3.0f * 5.9604645e-08f);

/* (near, far) of the ray's line through a box; 0 * inf (origin on a plane of a zero
 * direction component) reads as inside that slab; an EMPTY box gives near > far. */
static void slab(const ray_t *r, const float *lo, const float *hi, float *tn, float *tf) {
    float n = -INFINITY, f = INFINITY;
    for (int a = 0; a < 3; a++) {
        float pn = r->neg[a] ? hi[a] : lo[a], pf = r->neg[a] ? lo[a] : hi[a];
        float t0 = (pn - r->o[a]) * r->inv[a], t1 = (pf - r->o[a]) * r->inv[a];
        if (t0 == t0 && t0 > n) n = t0;
        if (t1 == t1 && t1 < f) f = t1;
    }
    *tn = n;
    *tf = f + fabsf(f) * (2.0f * GAMMA3);
}

static void cross(const float a[3], const float b[3], float c[3]) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static float dot(const float a[3], const float b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* Moller-Trumbore, then the own-box rule and the interval; returns t or INFINITY. */
static float triangle(const ray_t *r, const float *v) {
    float e1[3], e2[3], p[3], s[3], q[3];
    for (int a = 0; a < 3; a++) { e1[a] = v[3 + a] - v[a]; e2[a] = v[6 + a] - v[a]; s[a] = r->o[a] - v[a]; }
    cross(r->d, e2, p);
    float det = dot(e1, p);
    if (det == 0.0f) return INFINITY;
    float inv = 1.0f / det, u = dot(s, p) * inv;
    cross(s, e1, q);
    float w = dot(r->d, q) * inv, t = dot(e2, q) * inv;
    if (!(u >= 0.0f && w >= 0.0f && u + w <= 1.0f) || t != t) return INFINITY;
    float lo[3], hi[3], tn, tf;
    for (int a = 0; a < 3; a++) {
        lo[a] = fminf(fminf(v[a], v[3 + a]), v[6 + a]);
        hi[a] = fmaxf(fmaxf(v[a], v[3 + a]), v[6 + a]);
    }
    slab(r, lo, hi, &tn, &tf);
    if (!(tn <= tf)) return INFINITY;
    t = fminf(fmaxf(t, tn), tf) + 0.0f;  /* -0 reads as +0 */
    return (t >= r->tmin && t <= r->tmax) ? t : INFINITY;
}

typedef struct {  /* one ray's walk */
    const bvh_t *b;
    ray_t r;
    int query;
    float t;
    int32_t prim, n_leaves, steps, restarts, max_stack, n_hits, *leaves, leaf_cap;
} walk_t;

static float limit(const walk_t *w) { return (w->query == CLOSEST && w->t < w->r.tmax) ? w->t : w->r.tmax; }

/* The hit children of a node, sorted by (entry distance, slot). */
static int children(const walk_t *w, int32_t node, child_t *out) {
    int m = 0, n = w->b->width;
    for (int s = 0; s < n; s++) {
        int i = node * n + s;
        if (w->b->kind[i] == EMPTY) continue;
        float tn, tf;
        slab(&w->r, w->b->lo + 3 * i, w->b->hi + 3 * i, &tn, &tf);
        float entry = tn > w->r.tmin ? tn : w->r.tmin;
        if (!(entry <= tf && entry <= limit(w))) continue;
        child_t c = {entry, s, {w->b->kind[i], w->b->index[i], w->b->count[i]}};
        int j = m++;
        while (j > 0 && (out[j - 1].entry > c.entry || (out[j - 1].entry == c.entry && out[j - 1].slot > c.slot))) {
            out[j] = out[j - 1];
            j--;
        }
        out[j] = c;
    }
    return m;
}

/* Test a leaf; returns 1 when an any-hit query is done. Ties in t go to the smaller prim. */
static int leaf(walk_t *w, int32_t first, int32_t count) {
    if (w->n_leaves < w->leaf_cap) w->leaves[w->n_leaves] = first;
    w->n_leaves++;
    float lim = limit(w);
    for (int32_t row = first; row < first + count; row++) {
        float t = triangle(&w->r, w->b->tri + 9 * row);
        if (t == INFINITY || !(t <= lim)) continue;  /* INFINITY is a miss, even when lim is too */
        w->n_hits++;
        int32_t p = w->b->prim[row];
        if (t < w->t || (t == w->t && (w->prim < 0 || p < w->prim))) { w->t = t; w->prim = p; }
    }
    return w->query == ANY && w->prim >= 0;
}

static void push(entry_t *stack, int *size, int k, entry_t e) {
    if (*size == k) { memmove(stack, stack + 1, (size_t)(k - 1) * sizeof *stack); (*size)--; }  /* drop the oldest */
    stack[(*size)++] = e;
}

/* R(k): a short stack of k entries plus the restart trail (trail[level] = j < N-1: the j
 * nearest hit children finished; N-1: the last one in progress, a pop skips the level). Returns
 * 1 if it gave up at its iteration cap. */
static int restart(walk_t *w, int k, int cull, entry_t *stack) {
    const int n = w->b->width, last = n - 1;
    uint8_t trail[MAX_LEVELS] = {0};
    int size = 0, level = 0, visit = 1;
    ref_t ref = {NODE, 0, 0};
    child_t kids[MAX_WIDTH];
    long cap = ((long)w->b->nodes * n + 2) * (w->b->depth + 3) * 2;
    for (long it = 0; it < cap; it++) {
        if (visit) {
            w->steps++;
            if (ref.kind == NODE) {
                int m = children(w, ref.index, kids), deeper = 0;
                for (int l = level + 1; l <= w->b->depth; l++) deeper |= trail[l];
                int c = trail[level];
                int first = (c == last && deeper) ? m - 1 : c;  /* with zeros below, N-1 is a count */
                if (first >= 0 && first < m) {
                    if (m - first == 1) trail[level] = (uint8_t)last;
                    else if (k > 0)
                        for (int j = m - 1; j > first; j--)  /* far to near; the farthest carries the bit */
                            push(stack, &size, k, (entry_t){kids[j].ref, j == m - 1, kids[j].entry});
                    if (size > w->max_stack) w->max_stack = size;
                    ref = kids[first].ref;
                    level++;
                    continue;
                }
            } else if (leaf(w, ref.index, ref.count)) {
                if (size > w->max_stack) w->max_stack = size;
                return 0;
            }
            if (size > w->max_stack) w->max_stack = size;
        }
        int p = level - 1;  /* pop: the deepest level above whose counter is not "last" */
        while (p >= 0 && trail[p] == last) p--;
        if (p < 0) return 0;
        trail[p]++;
        memset(trail + p + 1, 0, (size_t)(MAX_LEVELS - p - 1));
        if (size == 0) {  /* restart from the root, following the trail */
            w->restarts++;
            ref = (ref_t){NODE, 0, 0};
            level = 0;
            visit = 1;
            continue;
        }
        entry_t e = stack[--size];
        if (e.last) trail[p] = (uint8_t)last;
        ref = e.ref;
        level = p + 1;
        visit = !(cull == CULL_DISTANCE && e.dist > limit(w));  /* a culled entry counts as finished */
    }
    return 1;
}

int trace(const bvh_t *b, int32_t n_rays, const float *org, const float *dir, const float *tmin,
          const float *tmax, int32_t k, int32_t cull, int32_t query, out_t *out) {
    if (b->width < 2 || b->width > MAX_WIDTH || b->depth + 1 >= MAX_LEVELS) return 1;
    int cap = k >= 0 ? k : b->depth * (b->width - 1) + 1;  /* F: a stack that never overflows */
    entry_t *stack = malloc(sizeof(entry_t) * (size_t)(cap > 0 ? cap : 1));
    if (!stack) return 2;
    for (int32_t i = 0; i < n_rays; i++) {
        walk_t w;
        memset(&w, 0, sizeof w);
        w.b = b;
        w.query = query;
        w.t = INFINITY;
        w.prim = -1;
        w.leaves = out->leaves + (long)i * out->leaf_cap;
        w.leaf_cap = out->leaf_cap;
        int valid = tmin[i] <= tmax[i], nonzero = 0;  /* NaN bounds compare false */
        for (int a = 0; a < 3; a++) {
            float o = org[3 * i + a], d = dir[3 * i + a];
            valid &= isfinite(o) && isfinite(d);
            nonzero |= d != 0.0f;
            w.r.o[a] = o;
            w.r.d[a] = d;
            w.r.neg[a] = signbit(d) != 0;
            w.r.inv[a] = d != 0.0f ? 1.0f / d : copysignf(INFINITY, d);
        }
        w.r.tmin = tmin[i];
        w.r.tmax = tmax[i];
        int gave_up = (valid && nonzero) ? restart(&w, cap, cull, stack) : 0;
        out->t[i] = w.t;
        out->prim[i] = w.prim;
        out->n_leaves[i] = w.n_leaves;
        out->steps[i] = w.steps;
        out->restarts[i] = w.restarts;
        out->max_stack[i] = w.max_stack;
        out->n_hits[i] = w.n_hits;
        out->exhausted[i] = (int8_t)gave_up;
    }
    free(stack);
    return 0;
}

/* Many trees in one call (the protocol's optional trace_batch): tree i is bvh_t trees[i]; its
 * rays are rays ray_start[i] ... ray_start[i + 1] - 1 of org, dir, tmin, tmax, and its answers
 * go to the same rows of out (every row's leaves [leaf_cap]). A loop over trace(): what a
 * renderer or a hardware model would do on its own side of the call, the Python side pays
 * one call per variant instead of one per tree. Returns 0, or the first tree's failing status
 * plus 16 times its index. */
int trace_batch(int32_t n_trees, const bvh_t *trees, const int32_t *ray_start, const float *org,
                const float *dir, const float *tmin, const float *tmax, int32_t k, int32_t cull,
                int32_t query, out_t *out) {
    for (int32_t i = 0; i < n_trees; i++) {
        long s = ray_start[i];
        out_t o = {out->t + s, out->prim + s, out->leaves + s * out->leaf_cap, out->leaf_cap,
                   out->n_leaves + s, out->steps + s, out->restarts + s, out->max_stack + s,
                   out->n_hits + s, out->exhausted + s};
        int status = trace(trees + i, ray_start[i + 1] - ray_start[i], org + 3 * s, dir + 3 * s,
                           tmin + s, tmax + s, k, cull, query, &o);
        if (status != 0) return status + 16 * i;
    }
    return 0;
}
