/* learned_tables: one level of the learned estimator's tables, a work-item per cell, on
 * devices with doubles (manylights/lights/learned_tables.py runs it; make_tables in
 * manylights/lights/learned.py is the same arithmetic in numpy, and its docstring says what
 * the estimates are). Every operation is the numpy version's, in its order, in float64
 * with one rounding each, so the tables are the same bit for bit on every device. */

#ifdef cl_khr_fp64
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

/* Cells cell0 .. cell0 + cells - 1 of one level. A cell's records are its keys
 * key_first[i] .. key_first[i + 1] - 1 (a group and the sums of the moments and of the
 * ratios). sums: (chunk, 2, nodes) scratch, the cell's per-node sums, a chunk's worth.
 * Coarser levels (parent_row NULL: the coarsest) write their estimates to est (cells,
 * nodes); the finest (table not NULL) its row of factors and whether it has one (lit):
 * a node's byte is the number of the FACTOR_ONE thresholds (learned.factor_thresholds) at
 * most its estimate's share of the cell's largest, at least LEARNED_FACTOR_MIN. */
kernel void learned_level(uint cell0, uint cells, uint nodes,
                          global const uint *key_first, global const uchar *key_group,
                          global const double *key_moment, global const double *key_ratio,
                          global const int *group_node, global const int *node_child,
                          global const int *interior, uint num_interior,
                          global const int *parent_row, global const double *above,
                          double prior_samples, global const double *thresholds,
                          global double *sums, global double *est,
                          global uchar *table, global uchar *lit)
{
    #pragma OPENCL FP_CONTRACT OFF
    uint gid = get_global_id(0);
    if (gid >= cells)
        return;
    uint i = cell0 + gid;
    global double *c = sums + (size_t)gid * 2u * nodes;
    global double *p = c + nodes;
    for (uint x = 0u; x < nodes; ++x) {
        c[x] = 0.0;
        p[x] = 0.0;
    }
    for (uint k = key_first[i]; k < key_first[i + 1u]; ++k) {
        int x = group_node[key_group[k]];
        c[x] = key_moment[k];
        p[x] = key_ratio[k];
    }
    /* Bottom-up: interior lists the interior nodes deepest first, so both children of a
     * node are done before it. */
    for (uint j = 0u; j < num_interior; ++j) {
        int x = interior[j], a = node_child[x];
        c[x] = c[a] + c[a + 1];
        p[x] = p[a] + p[a + 1];
    }
    double mean = p[0] > 0.0 ? c[0] / p[0] : 0.0;
    global const double *prior = parent_row ? above + (size_t)parent_row[i] * nodes : NULL;
    double top = 0.0;
    for (uint x = 0u; x < nodes; ++x) {
        double m = prior ? prior[x] : mean;
        double a = (c[x] + prior_samples * m) / (p[x] + prior_samples);
        if (!table)
            est[(size_t)i * nodes + x] = a;
        else {
            c[x] = a;
            top = a > top ? a : top;
        }
    }
    if (!table)
        return;
    global uchar *row = table + (size_t)i * LEARNED_NODES;
    lit[i] = top > 0.0;
    for (uint x = 0u; x < LEARNED_NODES; ++x) {
        uint q = LEARNED_FACTOR_ONE;
        if (top > 0.0 && x < nodes) {
            /* How many thresholds are at most the share (numpy's searchsorted, right). */
            double t = c[x] / top;
            uint lo = 0u, hi = LEARNED_FACTOR_ONE;
            while (lo < hi) {
                uint mid = (lo + hi) >> 1;
                if (thresholds[mid] <= t)
                    lo = mid + 1u;
                else
                    hi = mid;
            }
            q = max(lo, (uint)LEARNED_FACTOR_MIN);
        }
        row[x] = (uchar)q;
    }
}

#endif
