#include "redis_client.h"

#include <gtest/gtest.h>

#include "redis_fixture.h"

namespace quadcloud::redis {
namespace {

using redis_testing::RedisTest;
using redis_testing::RedisServerProcess;

TEST(RedisUrl, ParsesHostPortDbAndAuth) {
  auto u = parse_redis_url("redis://alice:s%40cret@cache.internal:6380/3");
  ASSERT_TRUE(u.is_ok()) << u.status().to_string();
  EXPECT_EQ(u->host, "cache.internal");
  EXPECT_EQ(u->port, 6380);
  EXPECT_EQ(u->db, 3);
  EXPECT_EQ(u->user, "alice");
  EXPECT_EQ(u->password, "s@cret");
  EXPECT_EQ(u->redacted(), "redis://alice:***@cache.internal:6380/3");

  auto d = parse_redis_url("redis://localhost");
  ASSERT_TRUE(d.is_ok());
  EXPECT_EQ(d->port, 6379);
  EXPECT_EQ(d->db, 0);
  EXPECT_TRUE(d->password.empty());

  auto p = parse_redis_url("redis://:pw@[::1]:7000");
  ASSERT_TRUE(p.is_ok()) << p.status().to_string();
  EXPECT_EQ(p->host, "::1");
  EXPECT_EQ(p->port, 7000);
  EXPECT_EQ(p->user, "");
  EXPECT_EQ(p->password, "pw");

  auto s = parse_redis_url("unix:///run/redis/redis.sock?db=2");
  ASSERT_TRUE(s.is_ok()) << s.status().to_string();
  EXPECT_EQ(s->socket_path, "/run/redis/redis.sock");
  EXPECT_EQ(s->db, 2);
}

TEST(RedisUrl, RejectsBadUrlsWithAReason) {
  for (const char* bad : {"http://host:6379", "redis://", "redis://host:0", "redis://host:99999",
                          "redis://host:port", "redis://host/notadb", "redis://u:%zz@host", "redis://u:%4@host",
                          "rediss://host", "unix://relative.sock", "unix:///x.sock?timeout=3", "redis://[::1"}) {
    auto u = parse_redis_url(bad);
    ASSERT_FALSE(u.is_ok()) << bad;
    EXPECT_EQ(u.status().code(), StatusCode::kInvalidArgument) << bad;
    EXPECT_FALSE(u.status().message().empty());
  }
}

TEST_F(RedisTest, TypedRepliesAndErrorReplies) {
  auto c = client();
  auto set = c->command({"SET", prefix_ + "k", std::string("a\0b", 3)});
  ASSERT_TRUE(set.is_ok()) << set.status().to_string();
  EXPECT_EQ(set->type, RedisReply::Type::kStatus);
  auto get = c->command({"GET", prefix_ + "k"});
  ASSERT_TRUE(get.is_ok());
  EXPECT_EQ(get->type, RedisReply::Type::kString);
  EXPECT_EQ(get->str, std::string("a\0b", 3));  // binary-safe
  auto incr = c->command({"INCRBY", prefix_ + "n", "41"});
  ASSERT_TRUE(incr.is_ok());
  EXPECT_EQ(incr->integer, 41);
  auto nil = c->command({"GET", prefix_ + "absent"});
  ASSERT_TRUE(nil.is_ok());
  EXPECT_TRUE(nil->is_nil());
  auto bad = c->command({"INCR", prefix_ + "k"});  // not an integer: an error reply
  ASSERT_FALSE(bad.is_ok());
  EXPECT_EQ(bad.status().code(), StatusCode::kInternal);
  EXPECT_FALSE(is_redis_unavailable(bad.status()));
  EXPECT_NE(bad.status().message().find("not an integer"), std::string::npos) << bad.status().message();
  // The connection is still usable after an error reply.
  EXPECT_TRUE(c->command({"PING"}).is_ok());
}

TEST_F(RedisTest, PipelineIsOneRoundTrip) {
  auto c = client();
  ASSERT_TRUE(c->connect().is_ok());
  const auto before = c->stats();
  auto replies = c->pipeline({{"RPUSH", prefix_ + "l", "x", "y"}, {"LRANGE", prefix_ + "l", "0", "-1"}, {"NOSUCHCMD"}});
  ASSERT_TRUE(replies.is_ok()) << replies.status().to_string();
  ASSERT_EQ(replies->size(), 3u);
  EXPECT_EQ((*replies)[0].integer, 2);
  ASSERT_EQ((*replies)[1].elements.size(), 2u);
  EXPECT_EQ((*replies)[1].elements[1].str, "y");
  EXPECT_EQ((*replies)[2].type, RedisReply::Type::kError);
  const auto after = c->stats();
  EXPECT_EQ(after.round_trips - before.round_trips, 1u);
  EXPECT_EQ(after.commands - before.commands, 3u);
}

TEST_F(RedisTest, ScriptsAreLoadedOnceAndAgainAfterAFlush) {
  auto c = client();
  RedisScript script("return redis.call('INCRBY', KEYS[1], ARGV[1])");
  auto a = c->eval(script, {prefix_ + "s"}, {"2"});
  ASSERT_TRUE(a.is_ok()) << a.status().to_string();
  EXPECT_EQ(a->integer, 2);
  auto b = c->eval(script, {prefix_ + "s"}, {"3"});
  ASSERT_TRUE(b.is_ok());
  EXPECT_EQ(b->integer, 5);
  EXPECT_EQ(c->stats().script_loads, 1u);
  ASSERT_TRUE(c->command({"SCRIPT", "FLUSH"}).is_ok());  // as after a restart: NOSCRIPT, then loaded again
  auto d = c->eval(script, {prefix_ + "s"}, {"1"});
  ASSERT_TRUE(d.is_ok()) << d.status().to_string();
  EXPECT_EQ(d->integer, 6);
  EXPECT_EQ(c->stats().script_loads, 2u);
}

TEST_F(RedisTest, ConnectsThroughAUnixSocketAndSelectsTheDb) {
  auto url = parse_redis_url("unix://" + server_->socket_path() + "?db=5");
  ASSERT_TRUE(url.is_ok()) << url.status().to_string();
  RedisClient c(*url);
  ASSERT_TRUE(c.command({"SET", prefix_ + "db5", "here"}).is_ok());
  auto tcp = client();
  EXPECT_TRUE(tcp->command({"GET", prefix_ + "db5"})->is_nil());  // db 0 over TCP does not see it
  ASSERT_TRUE(tcp->command({"SELECT", "5"}).is_ok());
  EXPECT_EQ(tcp->command({"GET", prefix_ + "db5"})->str, "here");
}

TEST_F(RedisTest, AuthFailureIsAConnectError) {
  auto url = parse_redis_url("redis://:wrong@127.0.0.1:" + std::to_string(server_->port()));
  RedisClient c(*url);
  auto r = c.command({"PING"});
  ASSERT_FALSE(r.is_ok());
  EXPECT_TRUE(is_redis_unavailable(r.status())) << r.status().to_string();
  EXPECT_NE(r.status().message().find("AUTH"), std::string::npos) << r.status().message();
  EXPECT_EQ(r.status().message().find("wrong"), std::string::npos) << "the password leaked into the message";
}

TEST(RedisClientDown, NoServerIsACleanErrorThenBackoffFailsFast) {
  // A port nothing listens on: connection refused at once.
  RedisUrl url;
  url.host = "127.0.0.1";
  url.port = 1;  // privileged and unused: connection refused
  RedisClientOptions o;
  o.backoff_min = std::chrono::milliseconds(60000);
  RedisClient c(url, o);
  auto first = c.command({"PING"});
  ASSERT_FALSE(first.is_ok());
  EXPECT_TRUE(is_redis_unavailable(first.status())) << first.status().to_string();
  auto second = c.command({"PING"});  // within the backoff: no connect attempt
  ASSERT_FALSE(second.is_ok());
  EXPECT_TRUE(is_redis_unavailable(second.status()));
  EXPECT_NE(second.status().message().find("next reconnect"), std::string::npos) << second.status().message();
  EXPECT_EQ(c.stats().connect_failures, 1u);
  EXPECT_EQ(c.stats().errors, 2u);
}

}  // namespace
}  // namespace quadcloud::redis
