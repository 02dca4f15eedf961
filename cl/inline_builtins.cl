/* Inline versions of the OpenCL builtins the hot loops use, first in every program.
 *
 * PoCL's builtin library, as the pyopencl wheel ships it, is compiled for a generic x86-64,
 * and LLVM will not inline a function built for other target features than its caller's (the
 * kernel is built for the host CPU): every vload4, fmin or dot in a traversal loop was a call,
 * with its vectors passed through memory (objdump of the PoCL cache showed 30 calls to
 * vload4 and 24 to fmin/fmax in one program). These are plain code the compiler inlines, with
 * the builtins' semantics where it matters: fmin/fmax return the other operand when one is
 * NaN (the slab test relies on it for 0 * inf), vload/vstore need only element alignment.
 * A macro maps each builtin name onto its version (PoCL's headers define the names as macros
 * too, hence the #undef), so every file below uses them unchanged. The host asks for them
 * (-DINLINE_BUILTINS, manylights.renderer.program.device_options) on PoCL's CPU device only: they use
 * clang's overloadable attribute and builtins, and other compilers inline their own. */

#ifdef INLINE_BUILTINS
#define ALWAYS_INLINE inline __attribute__((always_inline))
#define OVERLOAD ALWAYS_INLINE __attribute__((overloadable))

OVERLOAD float4 ml_vload4(size_t i, const global float *p)
{
    p += 4 * i;
    return (float4)(p[0], p[1], p[2], p[3]);
}
OVERLOAD int4 ml_vload4(size_t i, const global int *p)
{
    p += 4 * i;
    return (int4)(p[0], p[1], p[2], p[3]);
}
OVERLOAD float3 ml_vload3(size_t i, const global float *p)
{
    p += 3 * i;
    return (float3)(p[0], p[1], p[2]);
}
OVERLOAD float3 ml_vload3(size_t i, const private float *p)
{
    p += 3 * i;
    return (float3)(p[0], p[1], p[2]);
}
OVERLOAD void ml_vstore3(float3 v, size_t i, global float *p)
{
    p += 3 * i;
    p[0] = v.x;
    p[1] = v.y;
    p[2] = v.z;
}

OVERLOAD float ml_fmin(float a, float b) { return (a < b || b != b) ? a : b; }
OVERLOAD float ml_fmax(float a, float b) { return (a > b || b != b) ? a : b; }
OVERLOAD float ml_fabs(float x) { return as_float(as_uint(x) & 0x7fffffffu); }
/* IEEE square root, as the builtin (correctly rounded), without the call. */
OVERLOAD float ml_sqrt(float x) { return __builtin_sqrtf(x); }

/* The same for floatN and intN masks (N = 2, 3, 4), componentwise. */
#define ML_VECTOR_BUILTINS(N)                                                                 \
    OVERLOAD float##N ml_fmin(float##N a, float##N b) { return (a < b | b != b) ? a : b; }   \
    OVERLOAD float##N ml_fmax(float##N a, float##N b) { return (a > b | b != b) ? a : b; }   \
    OVERLOAD float##N ml_fmin(float##N a, float b) { return ml_fmin(a, (float##N)(b)); }     \
    OVERLOAD float##N ml_fmax(float##N a, float b) { return ml_fmax(a, (float##N)(b)); }     \
    OVERLOAD float##N ml_fabs(float##N x)                                                      \
    {                                                                                          \
        return as_float##N(as_uint##N(x) & (uint##N)(0x7fffffffu));                          \
    }                                                                                          \
    OVERLOAD float##N ml_select(float##N a, float##N b, int##N c) { return c < 0 ? b : a; }  \
    OVERLOAD int##N ml_select(int##N a, int##N b, int##N c) { return c < 0 ? b : a; }
ML_VECTOR_BUILTINS(2)
ML_VECTOR_BUILTINS(3)
ML_VECTOR_BUILTINS(4)
OVERLOAD float2 ml_sqrt(float2 x) { return (float2)(ml_sqrt(x.x), ml_sqrt(x.y)); }
OVERLOAD float3 ml_sqrt(float3 x) { return (float3)(ml_sqrt(x.x), ml_sqrt(x.y), ml_sqrt(x.z)); }
OVERLOAD float4 ml_sqrt(float4 x)
{
    return (float4)(ml_sqrt(x.x), ml_sqrt(x.y), ml_sqrt(x.z), ml_sqrt(x.w));
}

OVERLOAD int ml_isfinite(float x) { return ml_fabs(x) < INFINITY; }

OVERLOAD float ml_dot(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
OVERLOAD float ml_dot(float4 a, float4 b) { return a.x * b.x + a.y * b.y + a.z * b.z + a.w * b.w; }
OVERLOAD float3 ml_cross(float3 a, float3 b)
{
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

OVERLOAD float ml_copysign(float x, float y)
{
    return as_float((as_uint(x) & 0x7fffffffu) | (as_uint(y) & 0x80000000u));
}
/* Scaled by the largest component first, as the builtin is specified to be, so that a tiny or
 * huge vector (a cross product of short edges) does not underflow or overflow in the square
 * root; the zero vector stays zero. */
OVERLOAD float3 ml_normalize(float3 v)
{
    float d = ml_dot(v, v);
    if (d > 0x1.0p-100f && d < 0x1.0p100f)   /* no underflow or overflow: the direct way */
        return v * (1.0f / ml_sqrt(d));
    float m = ml_fmax(ml_fmax(ml_fabs(v.x), ml_fabs(v.y)), ml_fabs(v.z));
    if (!(m > 0.0f))
        return v;
    float3 w = v * (1.0f / m);
    return w * (1.0f / ml_sqrt(ml_dot(w, w)));
}

/* The high 64 bits of a 64 x 64-bit product, from four 32 x 32-bit ones. */
OVERLOAD ulong ml_mul_hi(ulong a, ulong b)
{
    ulong a_lo = a & 0xffffffffu, a_hi = a >> 32, b_lo = b & 0xffffffffu, b_hi = b >> 32;
    ulong p0 = a_lo * b_lo, p1 = a_lo * b_hi, p2 = a_hi * b_lo, p3 = a_hi * b_hi;
    ulong mid = (p0 >> 32) + (p1 & 0xffffffffu) + (p2 & 0xffffffffu);
    return p3 + (p1 >> 32) + (p2 >> 32) + (mid >> 32);
}

OVERLOAD float ml_select(float a, float b, int c) { return c ? b : a; }

OVERLOAD int ml_any(int4 c) { return (c.x | c.y | c.z | c.w) < 0; }

#undef vload4
#define vload4 ml_vload4
#undef vload3
#define vload3 ml_vload3
#undef vstore3
#define vstore3 ml_vstore3
#undef fmin
#define fmin ml_fmin
#undef fmax
#define fmax ml_fmax
#undef fabs
#define fabs ml_fabs
#undef isfinite
#define isfinite ml_isfinite
#undef dot
#define dot ml_dot
#undef cross
#define cross ml_cross
#undef select
#define select ml_select
#undef any
#define any ml_any
#undef sqrt
#define sqrt ml_sqrt
#undef copysign
#define copysign ml_copysign
#undef normalize
#define normalize ml_normalize
#undef mul_hi
#define mul_hi ml_mul_hi

#else
#define ALWAYS_INLINE inline
#endif
