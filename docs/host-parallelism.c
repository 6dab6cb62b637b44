// How much a second thread gains on this host for pure arithmetic: twelve
// independent chains of 256-bit FMAs (no memory traffic), once on one thread,
// then the same work on each of two threads at once, five rounds.
// cc -O2 -mavx2 -mfma -o host-parallelism docs/host-parallelism.c -lpthread
// ./host-parallelism 200000000     (docs/performance.md, twenty-fourth session)
#include <pthread.h>
#include <stdio.h>
#include <time.h>
#include <stdlib.h>
#include <immintrin.h>
static long N;
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
static void* work(void*a){ __m256d x[12]; __m256d m=_mm256_set1_pd(0.9999999), b=_mm256_set1_pd(1e-7);
 for(int k=0;k<12;k++) x[k]=_mm256_set1_pd(k);
 for(long i=0;i<N;i++){ for(int k=0;k<12;k++) x[k]=_mm256_fmadd_pd(x[k],m,b); __asm__ volatile("" : "+x"(x[0]),"+x"(x[1]),"+x"(x[2]),"+x"(x[3]),"+x"(x[4]),"+x"(x[5]),"+x"(x[6]),"+x"(x[7]),"+x"(x[8]),"+x"(x[9]),"+x"(x[10]),"+x"(x[11])); }
 double s=0; double o[4]; for(int k=0;k<12;k++){_mm256_storeu_pd(o,x[k]); s+=o[0]+o[1]+o[2]+o[3];} *(double*)a=s; return 0;}
int main(int c,char**v){ N=atol(v[1]); for(int r=0;r<5;r++){ double s1,s2[2]; double t0=now(); work(&s1); double t1=now()-t0;
 pthread_t th[2]; t0=now(); for(int i=0;i<2;i++) pthread_create(&th[i],0,work,&s2[i]); for(int i=0;i<2;i++) pthread_join(th[i],0); double t2=now()-t0;
 printf("[%g] round %d: 1 thread %.3f s (%.2f GFMA/s), 2 threads %.3f s, speed-up %.3f\n",s1+s2[0],r,t1,N*48/t1/1e9,t2,2*t1/t2);} }
