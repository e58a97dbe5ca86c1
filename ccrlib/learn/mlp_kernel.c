/* Single-input forward pass of a fully connected network: the compiled path of
 * ccrlib.learn.networks.FastPredictor, built and loaded by ccrlib/learn/native.py.
 *
 * At one input the pass is a chain of matrix-vector products, each too small for a BLAS call's
 * fixed cost to pay off, and bound by reading the weights (52 240 float64, 418 kB, for the
 * paper's network). The weights are therefore stored per layer as the bias followed by W^T,
 * (n_in, n_out) row-major, and each block of BLOCK outputs is accumulated in registers over the
 * whole input: every weight is read once, contiguously, with no reduction across lanes.
 *
 * The hidden activation is expit (tanh with its affine factors folded into the weights; see
 * FastPredictor) or relu; the last layer is linear. Arithmetic is float64 throughout.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

/* Must match ccrlib/learn/native.py's _Network (ctypes.Structure, native alignment). */
typedef struct {
    int32_t n_layers;      /* affine layers */
    int32_t activation;    /* 0: expit, 1: relu */
    const int32_t *sizes;  /* (n_layers + 1,) widths: sizes[0] inputs ... sizes[n_layers] outputs */
    const double *params;  /* per layer: bias (n_out,), then W^T (n_in, n_out) row-major */
    const double *input;   /* (sizes[0],) */
    double *work;          /* (2 * max(sizes[1 .. n_layers - 1]),) */
    double *output;        /* (sizes[n_layers],) */
} ccr_network;

#define BLOCK 32

static void affine(int n_in, int n_out, const double *restrict p, const double *restrict x,
                   double *restrict y)
{
    const double *restrict wt = p + n_out;
    int i0 = 0;
    for (; i0 + BLOCK <= n_out; i0 += BLOCK) {
        double acc[BLOCK];
        for (int i = 0; i < BLOCK; i++) acc[i] = p[i0 + i];
        for (int j = 0; j < n_in; j++) {
            const double xj = x[j];
            const double *restrict row = wt + (long)j * n_out + i0;
            for (int i = 0; i < BLOCK; i++) acc[i] += row[i] * xj;
        }
        for (int i = 0; i < BLOCK; i++) y[i0 + i] = acc[i];
    }
    for (; i0 + 8 <= n_out; i0 += 8) {
        double acc[8];
        for (int i = 0; i < 8; i++) acc[i] = p[i0 + i];
        for (int j = 0; j < n_in; j++) {
            const double xj = x[j];
            const double *restrict row = wt + (long)j * n_out + i0;
            for (int i = 0; i < 8; i++) acc[i] += row[i] * xj;
        }
        for (int i = 0; i < 8; i++) y[i0 + i] = acc[i];
    }
    for (; i0 < n_out; i0++) {
        double s = p[i0];
        for (int j = 0; j < n_in; j++) s += wt[(long)j * n_out + i0] * x[j];
        y[i0] = s;
    }
}

static void expit_inplace(int n, double *restrict y)
{
    /* The clamp keeps exp's argument finite, which the finite-math compilation may assume; it
     * moves expit by less than 1e-300 where it applies. NaN never reaches here (has_nan). */
    for (int i = 0; i < n; i++) {
        double a = fmin(fmax(y[i], -700.0), 700.0);
        y[i] = 1.0 / (1.0 + exp(-a));
    }
}

static void relu_inplace(int n, double *restrict y)
{
    for (int i = 0; i < n; i++) y[i] = y[i] > 0.0 ? y[i] : 0.0;
}

/* The tests of the values' bits, because finite-math compilation may remove isnan() and
 * isfinite(). A non-finite input, or a NaN pre-activation (inf - inf at absurdly large inputs),
 * gives an all-NaN output, as NumPy would; the clamp and the relu would otherwise turn that NaN
 * into a finite number. */
static int all_finite(int n, const double *x)
{
    for (int i = 0; i < n; i++) {
        uint64_t bits;
        memcpy(&bits, x + i, sizeof bits);
        if ((bits & 0x7ff0000000000000ULL) == 0x7ff0000000000000ULL) return 0;
    }
    return 1;
}

static int has_nan(int n, const double *x)
{
    int found = 0;
    for (int i = 0; i < n; i++) {
        uint64_t bits;
        memcpy(&bits, x + i, sizeof bits);
        found |= (bits & 0x7fffffffffffffffULL) > 0x7ff0000000000000ULL;
    }
    return found;
}

static void fill_nan(int n, double *y)
{
    const uint64_t nan_bits = 0x7ff8000000000000ULL;
    for (int i = 0; i < n; i++) memcpy(y + i, &nan_bits, sizeof nan_bits);
}

void ccr_network_forward(const ccr_network *net)
{
    const int32_t *sizes = net->sizes;
    const int last = net->n_layers - 1;
    const int n_outputs = sizes[net->n_layers];
    if (!all_finite(sizes[0], net->input)) {
        fill_nan(n_outputs, net->output);
        return;
    }
    int width = 0;
    for (int k = 1; k < net->n_layers; k++) width = sizes[k] > width ? sizes[k] : width;
    const double *p = net->params;
    const double *x = net->input;
    double *a = net->work, *b = net->work + width;
    for (int k = 0; k <= last; k++) {
        const int n_in = sizes[k], n_out = sizes[k + 1];
        double *y = k == last ? net->output : a;
        affine(n_in, n_out, p, x, y);
        if (has_nan(n_out, y)) {
            fill_nan(n_outputs, net->output);
            return;
        }
        if (k < last) {
            if (net->activation == 0) expit_inplace(n_out, y);
            else relu_inplace(n_out, y);
        }
        p += (long)n_out * (n_in + 1);
        x = y;
        double *t = a; a = b; b = t;
    }
}
