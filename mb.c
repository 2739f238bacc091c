#include "ps16.h"
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
int main(int argc,char**argv){
  int band=atoi(argv[1]), width=1024, reps=400;
  long n=(long)band*width;
  uint16_t*C=calloc(n+64,2);
  int32_t*La=(int32_t*)calloc(n+200,4)+48,*Lb=(int32_t*)calloc(n+200,4)+48,*tmp=calloc(band+100,4);
  uint16_t*Ua=(uint16_t*)calloc(n+200,2)+48,*Ub=(uint16_t*)calloc(n+200,2)+48,*tmp16=calloc(band+100,2);
  for(long i=0;i<n;i++)C[i]=(uint16_t)((i*2654435761u)>>20&1023);
  int m=0; double t0=now();
  for(int r=0;r<reps;r++){for(int x=0;x<width;x++) m=hs_path_step(C+x*band,x+1,band,La+x*band,x,band,m&1023,90,700,tmp,Lb+x*band); int32_t*s=La;La=Lb;Lb=s;}
  double t32=now()-t0; int m2=0; t0=now();
  for(int r=0;r<reps;r++){for(int x=0;x<width;x++) m2=hs_path_step16(C+x*band,x+1,band,Ua+x*band,x,band,m2&1023,90,700,tmp16,Ub+x*band); uint16_t*s=Ua;Ua=Ub;Ub=s;}
  double t16=now()-t0;
  /* check equality */
  int bad=0; for(long i=0;i<n;i++) if(La[i]!=Ua[i]) bad++;
  printf("band %d: 32-bit %.2f Gstep/s, 16-bit %.2f Gstep/s (x%.2f) mismatches %d m %d %d\n",band,n*reps/t32/1e9,n*reps/t16/1e9,t32/t16,bad,m,m2);
}
