// A tiny OpenIGTLink peer on the reference C++ library (Debian libopenigtlink-dev 1.11, header version 1),
// for trocar's interoperability tests and loss benchmark. Written for trocar; not part of the library.
//
//   igtl_peer serve PORT COUNT PERIOD_US   accept one client, send COUNT TRANSFORMs "NeedleToTracker" with
//                                          translation (i, 2, 3) mm every PERIOD_US, then one STRING, STATUS,
//                                          POSITION, POINT, IMAGE and POLYDATA, three SENSORs (a wrench and a
//                                          twist without unit, "arm/measured_cf", "arm/servo_cv"; joint torques
//                                          in mN*m, "haptic/servo_jf") and
//                                          two NDARRAYs (sawOpenIGTLink's (6, 3) float64 joint state,
//                                          "arm/measured_js"; an int16 (2, 3, 4) "Counts"); wait for the client to
//                                          close
//   igtl_peer receive HOST PORT COUNT      connect, receive COUNT messages (CRC checked by Unpack(1)) and print
//                                          one line per message; exit 0 after COUNT, 3 on a closed socket.
//                                          SENSOR lines: name ok length unit_hex prefix [unit^exp ...] : values;
//                                          NDARRAY lines: name ok type dim sizes... : values (row-major)
//
// Two bugs of Debian's 1.11, both fixed upstream: igtl::Array::SetValue / GetValue index element k * sizeof(T)
// (the peer uses SetArray / GetRawArray), and igtl::Unit::Append never advances its slot, so a unit of several
// factors keeps only the last (commit 099ab73, 2016; the peer packs units with the C API, igtl_unit_pack).
//   igtl_peer scene-receive HOST PORT SECONDS  connect to a scene server (trocar live --scene-serve), receive for
//                                          SECONDS (or until the server closes) and print what was decoded (below)
//   igtl_peer scene-listen PORT SECONDS    be the server a scene publisher connects to (3D Slicer's OpenIGTLinkIF
//                                          in server mode): print LISTENING, accept one client, then as scene-receive
//
// The scene modes print, after the first messages (FIRST i TYPE DEVICE, the first 16), one summary per device:
//   DEVICE name TYPE count bad rate_hz        rate = (count - 1) / (last - first receive time), steady clock;
//                                              bad = messages whose CRC or body the library refused
//   TRANSFORM name m00 m01 m02 m03 m10 .. m23  the last matrix, row-major (mm)
//   POLYDATA name npoints npolygons x y z     the last one; its first point
//   POINT name n name_1 x y z ...             the last list
//   STRING name text                          the last text
// and END total; exit 0 (2: no connection).
#include <chrono>
#include <cstdarg>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>
#include <unistd.h>

#include "igtlClientSocket.h"
#include "igtlImageMessage.h"
#include "igtlMessageHeader.h"
#include "igtlNDArrayMessage.h"
#include "igtlOSUtil.h"
#include "igtlPointMessage.h"
#include "igtlPolyDataMessage.h"
#include "igtlPositionMessage.h"
#include "igtlSensorMessage.h"
#include "igtlServerSocket.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTimeStamp.h"
#include "igtlTransformMessage.h"
#include "igtl_unit.h"

static void send(igtl::Socket* s, igtl::MessageBase* m) {
  m->Pack();
  s->Send(m->GetPackPointer(), m->GetPackSize());
}

static int serve(int port, int count, int period_us) {
  igtl::ServerSocket::Pointer server = igtl::ServerSocket::New();
  if (server->CreateServer(port) < 0) { std::fprintf(stderr, "cannot listen on %d\n", port); return 2; }
  std::printf("LISTENING %d\n", port);
  std::fflush(stdout);
  igtl::Socket::Pointer sock;
  for (int i = 0; i < 200 && !sock.IsNotNull(); ++i) sock = server->WaitForConnection(50);
  if (!sock.IsNotNull()) { std::fprintf(stderr, "no client\n"); return 2; }
  igtl::TimeStamp::Pointer ts = igtl::TimeStamp::New();
  igtl::TransformMessage::Pointer t = igtl::TransformMessage::New();
  t->SetDeviceName("NeedleToTracker");
  auto next = std::chrono::steady_clock::now();
  for (int i = 0; i < count; ++i) {
    igtl::Matrix4x4 m;
    igtl::IdentityMatrix(m);
    m[0][0] = 0; m[0][1] = -1; m[1][0] = 1; m[1][1] = 0;  // 90 degrees about z
    m[0][3] = (float)i; m[1][3] = 2.0f; m[2][3] = 3.0f;
    t->SetMatrix(m);
    ts->GetTime();
    t->SetTimeStamp(ts);
    send(sock, t);
    next += std::chrono::microseconds(period_us);
    if (period_us > 0) std::this_thread::sleep_until(next);  // absolute schedule: no drift
  }
  igtl::StringMessage::Pointer str = igtl::StringMessage::New();
  str->SetDeviceName("State");
  str->SetString("ENABLED");
  send(sock, str);
  igtl::StatusMessage::Pointer st = igtl::StatusMessage::New();
  st->SetDeviceName("Tracker");
  st->SetCode(igtl::StatusMessage::STATUS_NOT_READY);
  st->SetSubCode(-7);
  st->SetErrorName("NOT_READY");
  st->SetStatusString("warming up");
  send(sock, st);
  igtl::PositionMessage::Pointer pos = igtl::PositionMessage::New();
  pos->SetDeviceName("Probe");
  pos->SetPackType(igtl::PositionMessage::ALL);
  pos->SetPosition(1.5f, -2.5f, 3.5f);
  pos->SetQuaternion(0.0f, 0.0f, 0.6f, 0.8f);
  send(sock, pos);
  igtl::PointMessage::Pointer pt = igtl::PointMessage::New();
  pt->SetDeviceName("Targets");
  igtl::PointElement::Pointer e = igtl::PointElement::New();
  e->SetName("Entry");
  e->SetGroupName("Targets");
  e->SetRGBA(255, 0, 0, 255);
  e->SetPosition(10.0f, 20.0f, 30.0f);
  e->SetRadius(2.0f);
  e->SetOwner("trocar");
  pt->AddPointElement(e);
  send(sock, pt);
  igtl::ImageMessage::Pointer im = igtl::ImageMessage::New();
  int size[3] = {8, 6, 1};
  float spacing[3] = {0.5f, 0.25f, 1.0f};
  int off[3] = {0, 0, 0};
  im->SetDimensions(size);
  im->SetSpacing(spacing);
  im->SetScalarType(igtl::ImageMessage::TYPE_UINT8);
  im->SetDeviceName("Video");
  im->SetSubVolume(size, off);
  im->AllocateScalars();
  unsigned char* px = (unsigned char*)im->GetScalarPointer();
  for (int i = 0; i < 8 * 6; ++i) px[i] = (unsigned char)i;
  send(sock, im);
  igtl::PolyDataMessage::Pointer pd = igtl::PolyDataMessage::New();
  pd->SetDeviceName("TrackedSurface");
  igtl::PolyDataPointArray::Pointer pts = igtl::PolyDataPointArray::New();
  pts->AddPoint(0.0f, 0.0f, 0.0f);
  pts->AddPoint(1.0f, 0.0f, 0.0f);
  pts->AddPoint(0.0f, 1.0f, 0.0f);
  pts->AddPoint(1.0f, 1.0f, 0.5f);
  igtl::PolyDataCellArray::Pointer polys = igtl::PolyDataCellArray::New();
  igtlUint32 a[3] = {0, 1, 2}, b[3] = {1, 3, 2};
  polys->AddCell(3, a);
  polys->AddCell(3, b);
  pd->SetPoints(pts);
  pd->SetPolygons(polys);
  send(sock, pd);
  igtl::SensorMessage::Pointer cf = igtl::SensorMessage::New();  // sawOpenIGTLink's measured_cf: 6 values, no unit
  cf->SetDeviceName("arm/measured_cf");
  cf->SetLength(6);
  const double wrench[6] = {1.5, -2.25, 3.0, 0.125, -0.0625, 0.03125};
  for (int i = 0; i < 6; ++i) cf->SetValue(i, wrench[i]);
  send(sock, cf);
  igtl::SensorMessage::Pointer cv = igtl::SensorMessage::New();  // a twist (servo_cv): m/s then rad/s, no unit
  cv->SetDeviceName("arm/servo_cv");
  cv->SetLength(6);
  const double twist[6] = {0.01, -0.005, 0.0, 0.0, 0.0, 0.25};
  for (int i = 0; i < 6; ++i) cv->SetValue(i, twist[i]);
  send(sock, cv);
  igtl::SensorMessage::Pointer jf = igtl::SensorMessage::New();  // joint torques with a unit: milli N*m
  jf->SetDeviceName("haptic/servo_jf");
  jf->SetLength(3);
  igtl_unit_data nm;  // the C API: 1.11's igtl::Unit::Append keeps only the last factor (fixed upstream, 2016)
  igtl_unit_init(&nm);
  nm.prefix = IGTL_UNIT_PREFIX_MILLI;
  nm.unit[0] = IGTL_UNIT_SI_DERIVED_NEWTON;
  nm.exp[0] = 1;
  nm.unit[1] = IGTL_UNIT_SI_BASE_METER;
  nm.exp[1] = 1;
  jf->SetUnit(igtl_unit_pack(&nm));
  jf->SetValue(0, 12.5);
  jf->SetValue(1, -7.25);
  jf->SetValue(2, 1000.0);
  send(sock, jf);
  igtl::NDArrayMessage::Pointer js = igtl::NDArrayMessage::New();  // sawOpenIGTLink's measured_js, 3 joints
  js->SetDeviceName("arm/measured_js");
  double rows[18] = {1, 1, 1, 0.1, -0.2, 0.3, 1, 1, 1, 0.01, 0.02, -0.03, 0, 0, 0, 0, 0, 0};
  igtl::Array<igtl_float64>* ja = new igtl::Array<igtl_float64>;  // the message deletes it
  igtl::ArrayBase::IndexType js_size(2);
  js_size[0] = 6;
  js_size[1] = 3;
  ja->SetSize(js_size);
  ja->SetArray(rows);
  js->SetArray(igtl::NDArrayMessage::TYPE_FLOAT64, ja);
  send(sock, js);
  igtl::NDArrayMessage::Pointer counts = igtl::NDArrayMessage::New();
  counts->SetDeviceName("Counts");
  igtl_int16 c[24];
  for (int i = 0; i < 24; ++i) c[i] = (igtl_int16)(100 * i - 1000);
  igtl::Array<igtl_int16>* ca = new igtl::Array<igtl_int16>;
  igtl::ArrayBase::IndexType c_size(3);
  c_size[0] = 2;
  c_size[1] = 3;
  c_size[2] = 4;
  ca->SetSize(c_size);
  ca->SetArray(c);
  counts->SetArray(igtl::NDArrayMessage::TYPE_INT16, ca);
  send(sock, counts);
  char buf[64];
  sock->SetTimeout(5000);
  sock->Receive(buf, sizeof(buf));  // returns when the client closes (or after 5 s)
  sock->CloseSocket();
  return 0;
}

template <class M>
static typename M::Pointer body(igtl::Socket* s, igtl::MessageHeader* h, bool* ok) {
  typename M::Pointer m = M::New();
  m->SetMessageHeader(h);
  m->AllocatePack();
  s->Receive(m->GetPackBodyPointer(), m->GetPackBodySize());
  *ok = (m->Unpack(1) & igtl::MessageHeader::UNPACK_BODY) != 0;
  return m;
}

static int receive(const char* host, int port, int count) {
  igtl::ClientSocket::Pointer sock = igtl::ClientSocket::New();
  int r = -1;
  for (int i = 0; i < 500 && r != 0; ++i) {  // up to 10 s for the server to come up
    r = sock->ConnectToServer(host, port);
    if (r != 0) usleep(20000);
  }
  if (r != 0) { std::fprintf(stderr, "cannot connect to %s:%d\n", host, port); return 2; }
  igtl::MessageHeader::Pointer h = igtl::MessageHeader::New();
  for (int n = 0; n < count;) {
    h->InitPack();
    int got = sock->Receive(h->GetPackPointer(), h->GetPackSize());
    if (got == 0) { std::printf("CLOSED after %d\n", n); return 3; }
    if (got != h->GetPackSize()) continue;
    h->Unpack();
    const char* type = h->GetDeviceType();
    const char* dev = h->GetDeviceName();
    bool ok = false;
    if (!std::strcmp(type, "TRANSFORM")) {
      igtl::TransformMessage::Pointer m = body<igtl::TransformMessage>(sock, h, &ok);
      igtl::Matrix4x4 mat;
      m->GetMatrix(mat);
      std::printf("TRANSFORM %s %d %.6f %.6f %.6f %.6f\n", dev, ok, mat[0][3], mat[1][3], mat[2][3], mat[1][0]);
    } else if (!std::strcmp(type, "STRING")) {
      igtl::StringMessage::Pointer m = body<igtl::StringMessage>(sock, h, &ok);
      std::printf("STRING %s %d %s\n", dev, ok, m->GetString());
    } else if (!std::strcmp(type, "STATUS")) {
      igtl::StatusMessage::Pointer m = body<igtl::StatusMessage>(sock, h, &ok);
      std::printf("STATUS %s %d %d %lld %s\n", dev, ok, m->GetCode(), (long long)m->GetSubCode(), m->GetStatusString());
    } else if (!std::strcmp(type, "POSITION")) {
      igtl::PositionMessage::Pointer m = body<igtl::PositionMessage>(sock, h, &ok);
      float p[3], q[4];
      m->GetPosition(p);
      m->GetQuaternion(q);
      std::printf("POSITION %s %d %.4f %.4f %.4f %.4f %.4f %.4f %.4f\n", dev, ok, p[0], p[1], p[2], q[0], q[1], q[2], q[3]);
    } else if (!std::strcmp(type, "POINT")) {
      igtl::PointMessage::Pointer m = body<igtl::PointMessage>(sock, h, &ok);
      igtl::PointElement::Pointer e;
      float p[3] = {0, 0, 0};
      if (m->GetNumberOfPointElement() > 0) { m->GetPointElement(0, e); e->GetPosition(p); }
      std::printf("POINT %s %d %d %s %.4f %.4f %.4f\n", dev, ok, m->GetNumberOfPointElement(),
                  e.IsNotNull() ? e->GetName() : "-", p[0], p[1], p[2]);
    } else if (!std::strcmp(type, "POLYDATA")) {
      igtl::PolyDataMessage::Pointer m = body<igtl::PolyDataMessage>(sock, h, &ok);
      int np = m->GetPoints() ? m->GetPoints()->GetNumberOfPoints() : 0;
      int nc = m->GetPolygons() ? m->GetPolygons()->GetNumberOfCells() : 0;
      float last[3] = {0, 0, 0};
      if (np) m->GetPoints()->GetPoint(np - 1, last);
      std::printf("POLYDATA %s %d %d %d %.4f %.4f %.4f\n", dev, ok, np, nc, last[0], last[1], last[2]);
    } else if (!std::strcmp(type, "IMAGE")) {
      igtl::ImageMessage::Pointer m = body<igtl::ImageMessage>(sock, h, &ok);
      int s[3];
      m->GetDimensions(s);
      unsigned char* px = (unsigned char*)m->GetScalarPointer();
      std::printf("IMAGE %s %d %d %d %d %d\n", dev, ok, s[0], s[1], s[2], (int)px[s[0] * s[1] * m->GetNumComponents() - 1]);
    } else if (!std::strcmp(type, "SENSOR")) {
      igtl::SensorMessage::Pointer m = body<igtl::SensorMessage>(sock, h, &ok);
      igtl_unit_data u;
      igtl_unit_unpack(m->GetUnit(), &u);
      std::printf("SENSOR %s %d %u %016llx %d", dev, ok, m->GetLength(), (unsigned long long)m->GetUnit(), u.prefix);
      for (int i = 0; i < 6; ++i)
        if (u.unit[i]) std::printf(" %d^%d", u.unit[i], u.exp[i]);
      std::printf(" :");
      for (unsigned int i = 0; i < m->GetLength(); ++i) std::printf(" %.17g", m->GetValue(i));
      std::printf("\n");
    } else if (!std::strcmp(type, "NDARRAY")) {
      igtl::NDArrayMessage::Pointer m = body<igtl::NDArrayMessage>(sock, h, &ok);
      igtl::ArrayBase* a = m->GetArray();
      igtl::ArrayBase::IndexType size = a ? a->GetSize() : igtl::ArrayBase::IndexType();
      std::printf("NDARRAY %s %d %d %d", dev, ok, m->GetType(), (int)size.size());
      for (size_t i = 0; i < size.size(); ++i) std::printf(" %d", (int)size[i]);
      std::printf(" :");
      unsigned int n = a ? 1 : 0;  // GetNumberOfElements() is protected in 1.11
      for (size_t i = 0; i < size.size(); ++i) n *= size[i];
      for (unsigned int i = 0; i < n; ++i) {
        const void* raw = a->GetRawArray();
        switch (m->GetType()) {
          case igtl::NDArrayMessage::TYPE_FLOAT64: std::printf(" %.17g", ((const igtl_float64*)raw)[i]); break;
          case igtl::NDArrayMessage::TYPE_FLOAT32: std::printf(" %.9g", ((const igtl_float32*)raw)[i]); break;
          case igtl::NDArrayMessage::TYPE_INT16: std::printf(" %d", ((const igtl_int16*)raw)[i]); break;
          case igtl::NDArrayMessage::TYPE_UINT8: std::printf(" %d", ((const igtl_uint8*)raw)[i]); break;
          default: std::printf(" ?"); break;
        }
      }
      std::printf("\n");
    } else {
      sock->Skip(h->GetBodySizeToRead(), 0);
      std::printf("SKIPPED %s %s\n", type, dev);
    }
    std::fflush(stdout);
    ++n;
  }
  sock->CloseSocket();
  return 0;
}

#include <map>
#include <string>

struct Seen {
  std::string type;
  int count = 0, bad = 0;
  double first = 0, last = 0;
  std::string detail;
};

static double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

static std::string fmt(const char* f, ...) {
  char buf[4096];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof(buf), f, ap);
  va_end(ap);
  return buf;
}

// One message body decoded by the library; its summary line (without the leading TYPE name).
static std::string decode_scene(igtl::Socket* sock, igtl::MessageHeader* h, const char* type, bool* ok) {
  if (!std::strcmp(type, "TRANSFORM")) {
    igtl::TransformMessage::Pointer m = body<igtl::TransformMessage>(sock, h, ok);
    igtl::Matrix4x4 a;
    m->GetMatrix(a);
    std::string s;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) s += fmt(" %.6f", a[r][c]);
    return s;
  }
  if (!std::strcmp(type, "POLYDATA")) {
    igtl::PolyDataMessage::Pointer m = body<igtl::PolyDataMessage>(sock, h, ok);
    int np = m->GetPoints() ? m->GetPoints()->GetNumberOfPoints() : 0;
    int nc = m->GetPolygons() ? m->GetPolygons()->GetNumberOfCells() : 0;
    float p[3] = {0, 0, 0};
    if (np) m->GetPoints()->GetPoint(0, p);
    return fmt(" %d %d %.4f %.4f %.4f", np, nc, p[0], p[1], p[2]);
  }
  if (!std::strcmp(type, "POINT")) {
    igtl::PointMessage::Pointer m = body<igtl::PointMessage>(sock, h, ok);
    std::string s = fmt(" %d", m->GetNumberOfPointElement());
    for (int i = 0; i < m->GetNumberOfPointElement(); ++i) {
      igtl::PointElement::Pointer e;
      float p[3];
      m->GetPointElement(i, e);
      e->GetPosition(p);
      s += fmt(" %s %.4f %.4f %.4f", e->GetName(), p[0], p[1], p[2]);
    }
    return s;
  }
  if (!std::strcmp(type, "STRING")) {
    igtl::StringMessage::Pointer m = body<igtl::StringMessage>(sock, h, ok);
    return std::string(" ") + m->GetString();
  }
  sock->Skip(h->GetBodySizeToRead(), 0);
  *ok = true;
  return "";
}

static int scene_receive(igtl::Socket* sock, double seconds) {
  igtl::MessageHeader::Pointer h = igtl::MessageHeader::New();
  std::map<std::string, Seen> seen;
  const double t_end = now_s() + seconds;
  int total = 0;
  while (now_s() < t_end) {
    h->InitPack();
    int got = sock->Receive(h->GetPackPointer(), h->GetPackSize());
    if (got <= 0) break;  // closed by the publisher
    if (got != h->GetPackSize()) continue;
    const double t = now_s();
    h->Unpack();
    std::string type = h->GetDeviceType(), dev = h->GetDeviceName();
    bool ok = false;
    std::string detail = decode_scene(sock, h, type.c_str(), &ok);
    Seen& s = seen[dev];
    if (s.count == 0) s.first = t;
    s.type = type;
    s.count += 1;
    s.bad += ok ? 0 : 1;
    s.last = t;
    if (ok) s.detail = detail;
    if (total < 16) std::printf("FIRST %d %s %s\n", total, type.c_str(), dev.c_str());
    ++total;
  }
  for (auto& kv : seen) {
    const Seen& s = kv.second;
    double rate = s.count > 1 && s.last > s.first ? (s.count - 1) / (s.last - s.first) : 0.0;
    std::printf("DEVICE %s %s %d %d %.3f\n", kv.first.c_str(), s.type.c_str(), s.count, s.bad, rate);
    std::printf("%s %s%s\n", s.type.c_str(), kv.first.c_str(), s.detail.c_str());
  }
  std::printf("END %d\n", total);
  std::fflush(stdout);
  sock->CloseSocket();
  return 0;
}

static int scene_client(const char* host, int port, double seconds) {
  igtl::ClientSocket::Pointer sock = igtl::ClientSocket::New();
  int r = -1;
  for (int i = 0; i < 500 && r != 0; ++i) {
    r = sock->ConnectToServer(host, port);
    if (r != 0) usleep(20000);
  }
  if (r != 0) { std::fprintf(stderr, "cannot connect to %s:%d\n", host, port); return 2; }
  std::printf("CONNECTED %s %d\n", host, port);
  std::fflush(stdout);
  return scene_receive(sock, seconds);
}

static int scene_server(int port, double seconds) {
  igtl::ServerSocket::Pointer server = igtl::ServerSocket::New();
  if (server->CreateServer(port) < 0) { std::fprintf(stderr, "cannot listen on %d\n", port); return 2; }
  std::printf("LISTENING %d\n", port);
  std::fflush(stdout);
  igtl::Socket::Pointer sock;
  for (int i = 0; i < 200 && !sock.IsNotNull(); ++i) sock = server->WaitForConnection(50);
  if (!sock.IsNotNull()) { std::fprintf(stderr, "no client\n"); return 2; }
  std::printf("CONNECTED\n");
  std::fflush(stdout);
  return scene_receive(sock, seconds);
}

int main(int argc, char** argv) {
  if (argc == 5 && !std::strcmp(argv[1], "serve")) return serve(std::atoi(argv[2]), std::atoi(argv[3]), std::atoi(argv[4]));
  if (argc == 5 && !std::strcmp(argv[1], "receive")) return receive(argv[2], std::atoi(argv[3]), std::atoi(argv[4]));
  if (argc == 5 && !std::strcmp(argv[1], "scene-receive")) return scene_client(argv[2], std::atoi(argv[3]), std::atof(argv[4]));
  if (argc == 4 && !std::strcmp(argv[1], "scene-listen")) return scene_server(std::atoi(argv[2]), std::atof(argv[3]));
  std::fprintf(stderr,
               "usage: igtl_peer serve PORT COUNT PERIOD_US | receive HOST PORT COUNT | scene-receive HOST PORT SECONDS"
               " | scene-listen PORT SECONDS\n");
  return 2;
}
