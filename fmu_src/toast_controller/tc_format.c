/* The record file of the native controller's weights and cost map (written by
 * toast_controller/export/native_weights.py; format in fmu_src/README.md):
 *   "TOASTNW1" | u32 record count | records: u16 name length, name, u8 type, u32 count, data
 * all little-endian; types 1 int32, 2 float32, 3 float64, 4 bytes. The file must end after the
 * last record. Nothing in it is trusted: every length is checked against the file size. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tc_internal.h"

void tc_errorf(char *err, size_t err_len, const char *fmt, ...)
{
    va_list ap;
    if (err == NULL || err_len == 0)
        return;
    va_start(ap, fmt);
    vsnprintf(err, err_len, fmt, ap);
    va_end(ap);
}

static uint32_t rd_u32(const unsigned char *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static size_t type_size(int type)
{
    switch (type) {
    case TC_REC_INT32:
    case TC_REC_FLOAT32:
        return 4;
    case TC_REC_FLOAT64:
        return 8;
    case TC_REC_BYTES:
        return 1;
    default:
        return 0;
    }
}

void tc_records_free(TcRecordFile *file)
{
    free(file->bytes);
    free(file->records);
    memset(file, 0, sizeof *file);
}

int tc_records_read(const char *path, TcRecordFile *file, char *err, size_t err_len)
{
    FILE *f;
    long len;
    size_t pos, i;
    memset(file, 0, sizeof *file);
    if (path == NULL) {
        tc_errorf(err, err_len, "no file name given");
        return -1;
    }
    f = fopen(path, "rb");
    if (f == NULL) {
        tc_errorf(err, err_len, "%s: cannot open", path);
        return -1;
    }
    if (fseek(f, 0, SEEK_END) != 0 || (len = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fclose(f);
        tc_errorf(err, err_len, "%s: cannot determine the size", path);
        return -1;
    }
    file->size = (size_t)len;
    file->bytes = malloc(file->size > 0 ? file->size : 1);
    if (file->bytes == NULL || fread(file->bytes, 1, file->size, f) != file->size) {
        fclose(f);
        tc_records_free(file);
        tc_errorf(err, err_len, "%s: cannot read", path);
        return -1;
    }
    fclose(f);
    if (file->size < 12 || memcmp(file->bytes, "TOASTNW1", 8) != 0) {
        tc_records_free(file);
        tc_errorf(err, err_len, "%s: not a TOAST native record file (magic TOASTNW1)", path);
        return -1;
    }
    file->n_records = rd_u32(file->bytes + 8);
    if (file->n_records > 4096) {
        tc_errorf(err, err_len, "%s: %u records (at most 4096)", path, (unsigned)file->n_records);
        tc_records_free(file);
        return -1;
    }
    file->records = calloc(file->n_records > 0 ? file->n_records : 1, sizeof *file->records);
    if (file->records == NULL) {
        tc_records_free(file);
        tc_errorf(err, err_len, "%s: out of memory", path);
        return -1;
    }
    pos = 12;
    for (i = 0; i < file->n_records; ++i) {
        TcRecord *r = &file->records[i];
        size_t name_len, es;
        if (file->size - pos < 2) goto truncated;
        name_len = (size_t)file->bytes[pos] | ((size_t)file->bytes[pos + 1] << 8);
        pos += 2;
        if (name_len == 0 || name_len >= sizeof r->name || file->size - pos < name_len + 5) goto truncated;
        memcpy(r->name, file->bytes + pos, name_len);
        r->name[name_len] = '\0';
        pos += name_len;
        r->type = file->bytes[pos];
        r->count = rd_u32(file->bytes + pos + 1);
        pos += 5;
        es = type_size(r->type);
        if (es == 0) {
            tc_errorf(err, err_len, "%s: record '%s' has unknown type %d", path, r->name, r->type);
            tc_records_free(file);
            return -1;
        }
        if ((size_t)r->count > (file->size - pos) / es) goto truncated;
        r->data = file->bytes + pos;
        pos += es * r->count;
    }
    if (pos != file->size) {
        tc_errorf(err, err_len, "%s: %zu bytes after the last record", path, file->size - pos);
        tc_records_free(file);
        return -1;
    }
    return 0;
truncated:
    tc_errorf(err, err_len, "%s: truncated or corrupt at byte %zu", path, pos);
    tc_records_free(file);
    return -1;
}

const TcRecord *tc_records_find(const TcRecordFile *file, const char *name, int type, uint32_t count,
                                char *err, size_t err_len)
{
    uint32_t i;
    for (i = 0; i < file->n_records; ++i) {
        const TcRecord *r = &file->records[i];
        if (strcmp(r->name, name) != 0)
            continue;
        if (r->type != type) {
            tc_errorf(err, err_len, "record '%s' has type %d, expected %d", name, r->type, type);
            return NULL;
        }
        if (count != 0 && r->count != count) {
            tc_errorf(err, err_len, "record '%s' has %u values, expected %u", name, (unsigned)r->count,
                      (unsigned)count);
            return NULL;
        }
        return r;
    }
    tc_errorf(err, err_len, "record '%s' is missing", name);
    return NULL;
}

void tc_record_int32(const TcRecord *r, int32_t *out)
{
    uint32_t i;
    for (i = 0; i < r->count; ++i) {
        uint32_t u = rd_u32(r->data + 4 * i);
        memcpy(&out[i], &u, 4);
    }
}

void tc_record_float32(const TcRecord *r, float *out)
{
    uint32_t i;
    for (i = 0; i < r->count; ++i) {
        uint32_t u = rd_u32(r->data + 4 * i);
        memcpy(&out[i], &u, 4);
    }
}

void tc_record_float64(const TcRecord *r, double *out)
{
    uint32_t i;
    for (i = 0; i < r->count; ++i) {
        uint64_t u = (uint64_t)rd_u32(r->data + 8 * i) | ((uint64_t)rd_u32(r->data + 8 * i + 4) << 32);
        memcpy(&out[i], &u, 8);
    }
}
